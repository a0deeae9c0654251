"""Vision velocities from a stereo capture being written: the live pair source of `visnav nav --live --pairs`.

`live_velocities(dive)` follows the dive's `stereo/frames.csv` while a capture (`stereo_rig.capture`, or any
`stereo_rig.dive.pairs.PairWriter`) appends to it: a pair is read as soon as its line is complete (the writer
renames both images into place before it appends the line), rectified as the dive's calibration says, and its
motion from the previous pair measured by the stereo odometry (`stereo.StereoOdometry`, the dive settings of
`stereo.odometry_config`); each motion becomes one VelocityRow (camera frame, midpoint time), exactly as the
recorded path's `pipeline.run_odometry` makes them. A motion that cannot be measured gives an invalid row
(NaN, never zeros), and so does an interval far from the recent ones (a clock jump); a pair that cannot be read is skipped and the next motion spans the gap. When no new pair
has come for `stale_s` the source is logged as stopped, and as resumed when pairs come again. The source waits
for frames.csv when the capture has not started yet; pairs listed before it starts are not live and not used.
"""
from __future__ import annotations

import logging
import threading
from collections import deque
from pathlib import Path
from typing import Iterator

import numpy as np

from stereo_rig.dive.velocities import VelocityRow
from visnav.odometry.pipeline import NAN6, measured_row, untrusted_interval
from visnav.odometry.sequences import FrameError

log = logging.getLogger(__name__)
RECENT_INTERVALS = 20                # pair intervals the live check takes the median of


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
    intervals = deque(maxlen=RECENT_INTERVALS)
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
            row, prev = _pair(vo, seq, i, prev, intervals)
            if row is not None:
                yield row
        done = count


def _pair(vo, seq, i: int, prev, intervals: deque):
    """(the row of pair i against `prev` (None for the first readable pair), the new prev); `intervals` holds the
    last pair intervals (s). An interval far from their median gives no velocity (pipeline.untrusted_interval) and
    leaves its pair suspect: when the next pair then does not follow it, the suspect's time was the glitch and
    the next pair takes its place."""
    try:
        left, right = seq.load(i)
    except FrameError as exc:
        log.warning(f"pair {i} skipped: {exc}")
        return None, prev
    t, frame = float(seq.t_s[i]), vo.frame(left, right)
    if prev is None:
        return None, (t, frame, right, False)
    t0, frame0, _, suspect = prev
    if not t > t0:
        row = VelocityRow(t, NAN6, NAN6, 0, False, 0.0, "constant_velocity",
                          f"pair time {t:.6f} s does not follow {t0:.6f} s")
        return row, ((t, frame, right, False) if suspect else prev)
    m = vo.motion(frame0, frame, right)
    untrusted = untrusted_interval(t - t0, 1, float(np.median(intervals))) if intervals else None
    intervals.append(t - t0)            # every interval: a lasting change of rate becomes the median
    if untrusted:
        return VelocityRow(0.5 * (t + t0), NAN6, NAN6, m.inliers, False, 0.0, "measured", untrusted), \
            (t, frame, right, True)
    if not m.valid:
        return VelocityRow(0.5 * (t + t0), NAN6, NAN6, m.inliers, False, 0.0, "constant_velocity",
                           f"motion not measured: {m.reason or 'invalid'}"), (t, frame, right, False)
    return measured_row(m, t0, t), (t, frame, right, False)
