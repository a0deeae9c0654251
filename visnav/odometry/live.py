"""Vision velocities from a stereo capture being written: the live pair source of `visnav nav --live --pairs`.

`live_velocities(dive)` follows the dive's `stereo/frames.csv` while a capture (`stereo_rig.capture`, or any
`stereo_rig.dive.pairs.PairWriter`) appends to it: a pair is read as soon as its line is complete (the writer
renames both images into place before it appends the line), rectified as the dive's calibration says, and its
motion from the previous pair measured by the stereo odometry (`stereo.StereoOdometry`, the dive settings of
`stereo.odometry_config`); each motion becomes one VelocityRow (camera frame, midpoint time), exactly as the
recorded path's `pipeline.run_odometry` makes them. A motion that cannot be measured gives an invalid row
(NaN, never zeros); a pair that cannot be read is skipped and the next motion spans the gap. When no new pair
has come for `stale_s` the source is logged as stopped, and as resumed when pairs come again. The source waits
for frames.csv when the capture has not started yet; pairs listed before it starts are not live and not used.
"""
from __future__ import annotations

import logging
import threading
from pathlib import Path
from typing import Iterator

from stereo_rig.dive.velocities import VelocityRow
from visnav.odometry.pipeline import NAN6, measured_row
from visnav.odometry.sequences import FrameError

log = logging.getLogger(__name__)


def live_velocities(dive: str | Path, stop: threading.Event, poll_s: float = 0.02, stale_s: float = 2.0,
                    fast: bool = True) -> Iterator[VelocityRow]:
    """VelocityRows of the pairs appended to `dive`/stereo until `stop` is set (`fast`: odometry_config's
    fast settings, about three quarters of the default's CPU time)."""
    from stereo_rig.dive.pairs import PairsError
    from visnav.devices.transports import SourceWatch
    from visnav.odometry.sequences import read_dive_stereo
    from visnav.odometry.stereo import StereoOdometry, odometry_config

    while not (Path(dive) / "stereo" / "frames.csv").is_file():     # the capture has not started yet
        if stop.wait(0.1):
            return
    seq = read_dive_stereo(dive)
    vo = StereoOdometry(seq.camera, odometry_config("dive", "sift", fast))
    watch = SourceWatch(f"pairs {Path(dive) / 'stereo'}", stale_s)
    done, prev = len(seq), None          # pairs already listed when it starts were captured before: not live
    while not stop.is_set():
        try:
            count = seq.refresh()
        except (PairsError, OSError) as exc:
            log.warning(f"{exc}; reading it again")
            count = done
        if count <= done:
            watch.check()
            stop.wait(poll_s)
            continue
        for i in range(done, count):
            watch.seen()
            row, prev = _pair(vo, seq, i, prev)
            if row is not None:
                yield row
        done = count


def _pair(vo, seq, i: int, prev):
    """(the row of pair i against `prev` (None for the first readable pair), the new prev)."""
    try:
        left, right = seq.load(i)
    except FrameError as exc:
        log.warning(f"pair {i} skipped: {exc}")
        return None, prev
    t, frame = float(seq.t_s[i]), vo.frame(left, right)
    if prev is None:
        return None, (t, frame, right)
    t0, frame0, _ = prev
    if not t > t0:
        return VelocityRow(t, NAN6, NAN6, 0, False, 0.0, "constant_velocity",
                           f"pair time {t:.6f} s does not follow {t0:.6f} s"), prev
    m = vo.motion(frame0, frame, right)
    if not m.valid:
        return VelocityRow(0.5 * (t + t0), NAN6, NAN6, m.inliers, False, 0.0, "constant_velocity",
                           f"motion not measured: {m.reason or 'invalid'}"), (t, frame, right)
    return measured_row(m, t0, t), (t, frame, right)

