"""Run an odometry estimator along a sequence: the pose chain, velocity rows and reports.

The estimator prepares a frame from its images (`frame`) and measures the motion
between two prepared frames (`motion`). While one motion is computed, the next two
frames are prepared in worker threads (OpenCV and numba release the interpreter),
so `prepare` must be thread-safe.
Frames that cannot be read are skipped and reported; the next motion then spans
the gap. A motion that cannot be measured is replaced by the last valid velocity
(constant-velocity prediction); its row is invalid and says so, and a note goes to
`report`. Poses are camera-to-world, frame 0 the identity.
"""
from __future__ import annotations

from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from stereo_rig.dive.velocities import VelocityRow
from visnav.odometry.sequences import FrameError, SequenceError
from visnav.odometry.velocity import motion_of, twist

NAN6 = np.full(6, np.nan)
LOOKAHEAD = 2                          # frames prepared at once in worker threads, beside the motion estimate


@dataclass
class OdometryResult:
    """Poses (N x 4 x 4, camera-to-world), one VelocityRow per consecutive frame pair, skipped frames
    (index, reason) and the indices whose pose is a constant-velocity prediction."""
    poses: np.ndarray
    rows: list[VelocityRow]
    skipped: list[tuple[int, str]] = field(default_factory=list)
    predicted: list[int] = field(default_factory=list)


def measured_row(m, t_prev_s: float, t_s: float, note: str = "") -> VelocityRow:
    """The VelocityRow of a valid Motion `m` between frames at t_prev_s and t_s: the mean twist at the
    midpoint, variances diag(covariance) / dt^2, NaN for what the method does not observe."""
    dt = t_s - t_prev_s
    unobserved = ~np.array(m.observed)
    velocity = np.where(unobserved, np.nan, twist(m.T_p_c, dt))
    variance = np.where(unobserved, np.nan, np.diag(m.covariance) / dt ** 2)
    return VelocityRow(0.5 * (t_s + t_prev_s), velocity, variance, m.inliers, True, m.score, "measured", note)


def run_odometry(n_frames: int, t_s: np.ndarray, prepare: Callable[[int], object], measure: Callable,
                 report: Callable[[str], None] = lambda s: None,
                 progress: Callable[[int], None] = lambda i: None) -> OdometryResult:
    """Chain the motions of frames 0..n_frames-1. `prepare(i)` gives a frame (FrameError when it cannot be
    read); `measure(prev, curr)` gives a Motion (see stereo.Motion) or raises FrameError."""
    if n_frames < 2:
        raise SequenceError(f"the sequence has {n_frames} frame(s); odometry needs at least 2")
    poses = np.repeat(np.eye(4)[None], n_frames, axis=0)
    rows: list[VelocityRow] = []
    out = OdometryResult(poses, rows)
    velocity = None                    # last valid velocity, for constant-velocity prediction
    last = None                        # (index, prepared frame) of the last readable frame

    def predict(k: int, reason: str) -> None:
        dt = max(0.0, t_s[k] - t_s[k - 1])
        step = motion_of(np.nan_to_num(velocity), dt) if velocity is not None else np.eye(4)
        poses[k] = poses[k - 1] @ step
        out.predicted.append(k)
        rows.append(VelocityRow(0.5 * (t_s[k] + t_s[k - 1]), NAN6, NAN6, 0, False, 0.0, "constant_velocity", reason))
        held = "the last valid velocity" if velocity is not None else "no motion (no valid velocity yet)"
        report(f"frame {k}: {reason}; pose predicted with {held}")

    with ThreadPoolExecutor(max_workers=LOOKAHEAD) as pool:
        ahead = deque(pool.submit(prepare, i) for i in range(min(LOOKAHEAD, n_frames)))
        for k in range(n_frames):
            try:
                frame = ahead.popleft().result()
            except FrameError as exc:
                frame, error = None, str(exc)
            if k + LOOKAHEAD < n_frames:
                ahead.append(pool.submit(prepare, k + LOOKAHEAD))
            progress(k)
            if frame is None:
                out.skipped.append((k, error))
                report(f"frame {k} skipped: {error}")
                if k > 0:
                    predict(k, f"frame skipped ({error})")
                continue
            if last is None:
                if k > 0:
                    predict(k, "no earlier readable frame")
                last = (k, frame)
                continue
            j, prev = last
            last = (k, frame)
            dt = t_s[k] - t_s[j]
            if not dt > 0:
                out.predicted.append(k)
                poses[k] = poses[j]
                rows.append(VelocityRow(float(t_s[k]), NAN6, NAN6, 0, False, 0.0, "constant_velocity",
                                        f"frame time {t_s[k]:.6f} s does not follow {t_s[j]:.6f} s"))
                report(f"frame {k}: time {t_s[k]:.6f} s does not follow frame {j} ({t_s[j]:.6f} s); pose held")
                continue
            m = measure(prev, frame)
            if not m.valid:
                predict(k, f"motion not measured: {m.reason or 'invalid'}")
                continue
            poses[k] = poses[j] @ m.T_p_c
            rows.append(measured_row(m, t_s[j], t_s[k], f"spans frames {j}-{k}" if j != k - 1 else ""))
            velocity = rows[-1].velocity
    if len(out.skipped) >= n_frames - 1:
        raise SequenceError(f"only {n_frames - len(out.skipped)} of {n_frames} frames could be read: "
                            + "; ".join(r for _, r in out.skipped[:3]))
    return out
