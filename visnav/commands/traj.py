"""`visnav traj`: compare an estimated trajectory with a reference (ATE, RPE, end-point drift) as JSON."""
from __future__ import annotations

import argparse
import logging
from pathlib import Path

import numpy as np

from stereo_rig.core.config import count
from stereo_rig.core.jsonio import json_text, write_json

log = logging.getLogger(__name__)


def load_pair(est_path: Path, ref_path: Path, fmt: str) -> tuple[np.ndarray, np.ndarray]:
    """(est, ref) N x 4 x 4 poses of the same instants: KITTI files pose by pose (same count), TUM files by
    interpolating the reference at the estimate's times (those outside the reference are left out)."""
    from stereo_rig.core.trajectory import TrajectoryError, read_kitti_poses, read_tum
    if fmt == "kitti":
        est, ref = read_kitti_poses(est_path), read_kitti_poses(ref_path)
        if len(est) != len(ref):
            raise TrajectoryError(f"{est_path}: {len(est)} poses but {ref_path} has {len(ref)} (KITTI files "
                                  f"pair pose by pose)")
        return est, ref
    est, ref = read_tum(est_path), read_tum(ref_path)
    inside, ref_at_est = ref.associate(est.t_s, f"{est_path} against {ref_path}")
    return est.poses()[inside], ref_at_est.poses()


def traj_command(args) -> int:
    from visnav.trajectory_metrics import compare
    est, ref = load_pair(Path(args.est), Path(args.ref), args.format)
    errors = compare(est, ref, args.align, args.delta)
    result = {"estimate": str(args.est), "reference": str(args.ref), "format": args.format, **errors.as_dict()}
    if args.json:
        write_json(result, args.json)
    log.info(f"{errors.poses} poses over {errors.path_length_m:.2f} m: end {errors.end_error_percent:.2f} % "
             f"({errors.end_error_m:.3f} m), rotation {errors.rotation_drift_deg_per_m:.4f} deg/m, "
             f"ATE {errors.ate_rmse_m:.3f} m, RPE({errors.rpe_delta_frames}) {errors.rpe_trans_rmse_m:.3f} m "
             f"{errors.rpe_rot_rmse_deg:.3f} deg")
    if args.json is None:
        print(json_text(result), end="")
    return 0


def add_traj(parser: argparse.ArgumentParser) -> None:
    """Arguments of `visnav traj`."""
    parser.epilog = ("example:\n  visnav traj out/poses.txt ../shared/data/vo/kitti_seq_a/poses.txt --format kitti "
                     "--json out/traj.json\n  visnav traj nav/trajectory.tum DIVE/truth/trajectory.tum --format tum "
                     "--align se3 --json out/traj.json")
    parser.add_argument("est", metavar="EST", help="estimated trajectory")
    parser.add_argument("ref", metavar="REF", help="reference (ground-truth) trajectory")
    parser.add_argument("--format", choices=("kitti", "tum"), default="kitti", help="file format (default: %(default)s)")
    parser.add_argument("--json", metavar="OUT", help="write the figures here (default: print them)")
    parser.add_argument("--align", choices=("first", "se3"), default="first",
                        help="first: both relative to their first pose (drift); se3: best rigid fit of the "
                             "positions (default: %(default)s)")
    parser.add_argument("--delta", type=count.arg_type(int), default=1, metavar="N", help="RPE step in poses (default: %(default)s)")
    parser.set_defaults(run=traj_command)


PARSERS = {"traj": add_traj}
