"""Run an odometry estimator along a sequence: the pose chain, velocity rows and reports.

The estimator prepares a frame from its images (`frame`) and measures the motion
between two prepared frames (`motion`). While one motion is computed, the next two
frames are prepared in worker threads (OpenCV and numba release the interpreter),
so `prepare` must be thread-safe.
Frames that cannot be read are skipped and reported; the next motion then spans
the gap. A motion that cannot be measured is replaced by the last valid velocity
(constant-velocity prediction); its row is invalid and says so, and a note goes to
`report`. Poses are camera-to-world, frame 0 the identity.

Frame times are checked before they divide a motion: a frame whose time is out of line with both neighbours
(moved back or forward by a clock glitch) is skipped like an unreadable one, so the motion around it spans
the two good frames; a frame whose time does not follow the last one is skipped too (never the reference of
the next); and an interval more than MAX_INTERVAL_RATIO times longer or shorter than the sequence's median
frame interval (times the frames it spans) still chains the pose but gives no valid velocity: a velocity
that reaches the navigation filter never comes from an interval it cannot trust.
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
MAX_INTERVAL_RATIO = 4.0               # a frame interval this far from the median one is not trusted


def median_interval_s(t_s: np.ndarray) -> float:
    """The sequence's median frame interval (s) over its increasing steps; NaN when it has none."""
    dt = np.diff(np.asarray(t_s, float))
    dt = dt[dt > 0]
    return float(np.median(dt)) if len(dt) else float("nan")


def time_outliers(t_s: np.ndarray) -> np.ndarray:
    """Frames whose time lies outside the interval of their two neighbours while those two are a plausible
    two frames apart (a single timestamp moved back or forward); bool (N,)."""
    t = np.asarray(t_s, float)
    out = np.zeros(len(t), bool)
    nominal = median_interval_s(t)
    if len(t) < 3 or not nominal > 0:
        return out
    prev, mid, nxt = t[:-2], t[1:-1], t[2:]
    span = nxt - prev
    plausible = (span > 0) & (span <= 2 * MAX_INTERVAL_RATIO * nominal)
    out[1:-1] = plausible & ((mid < prev) | (mid > nxt))
    return out


def untrusted_interval(dt: float, frames: int, nominal: float) -> str | None:
    """Why an interval of dt s over `frames` frame steps cannot divide a motion, or None."""
    expected = nominal * frames
    if nominal > 0 and not expected / MAX_INTERVAL_RATIO <= dt <= expected * MAX_INTERVAL_RATIO:
        return (f"interval {dt:.3f} s over {frames} frame(s) is not within {MAX_INTERVAL_RATIO:g}x of the median "
                f"{expected:.3f} s: its velocity is not trusted")
    return None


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
    nominal, outliers = median_interval_s(t_s), time_outliers(t_s)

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
            if frame is not None and outliers[k]:
                frame, error = None, (f"frame time {t_s[k]:.6f} s is out of line with frames {k - 1} and {k + 1} "
                                      f"({t_s[k - 1]:.6f}, {t_s[k + 1]:.6f} s)")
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
            dt = t_s[k] - t_s[j]
            if not dt > 0:                 # skipped: the next frame is measured against frame j again
                out.predicted.append(k)
                poses[k] = poses[j]
                rows.append(VelocityRow(float(t_s[k]), NAN6, NAN6, 0, False, 0.0, "constant_velocity",
                                        f"frame time {t_s[k]:.6f} s does not follow {t_s[j]:.6f} s"))
                report(f"frame {k}: time {t_s[k]:.6f} s does not follow frame {j} ({t_s[j]:.6f} s); pose held")
                continue
            last = (k, frame)
            m = measure(prev, frame)
            if not m.valid:
                predict(k, f"motion not measured: {m.reason or 'invalid'}")
                continue
            poses[k] = poses[j] @ m.T_p_c
            untrusted = untrusted_interval(dt, k - j, nominal)
            if untrusted:
                rows.append(VelocityRow(0.5 * (t_s[k] + t_s[j]), NAN6, NAN6, m.inliers, False, 0.0, "measured",
                                        untrusted))
                report(f"frame {k}: {untrusted}")
                continue
            rows.append(measured_row(m, t_s[j], t_s[k], f"spans frames {j}-{k}" if j != k - 1 else ""))
            velocity = rows[-1].velocity
    if len(out.skipped) >= n_frames - 1:
        raise SequenceError(f"only {n_frames - len(out.skipped)} of {n_frames} frames could be read: "
                            + "; ".join(r for _, r in out.skipped[:3]))
    return out
