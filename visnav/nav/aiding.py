"""The aiding switch: which source corrects the inertial solution, as an explicit state machine.

After Ahmad et al., "A Method for Estimating the Motion of a Marine ROV using an Underwater Vision System"
(../shared/papers/rov-motion-from-vision-sift-svd-ins-aiding.txt, Fig. 6 and section 2.6): GPS while at the
surface, DVL bottom track during the descent and at altitude, the vision velocity once the vehicle is closer
to the seabed than the DVL can measure, and pure inertial (with depth and heading) when nothing is valid.

Priority GPS > DVL > vision > inertial. Each source has a usability, decided per report:
- GPS: a fix, and the vehicle shallower than `surface_depth_m`;
- DVL: the report says velocity valid (bottom lock) and its altitude lies in [dvl_min, dvl_max];
- vision: the odometry's quality flag is good and it has at least `vision_min_inliers` inliers;
and becomes unusable when no report has come for `timeout_s` or `timeout_intervals` times the source's last
report interval, whichever is longer (vision at 0.7 Hz is not timed out between its frames).
The switch leaves the active source at its first unusable report: a failed source is left at once, so the
next source's next usable report is fused (no blind seconds). The hysteresis applies to switching back: a
source of higher priority than a working active one takes over only after it has been usable for `rise_s`,
so a DVL flickering at its minimum range does not make the switch chatter. With no source active (inertial)
any usable source is taken at once. Only reports that are themselves usable are ever fused: an invalid DVL
report is never turned into a zero velocity. `switch_delays` says, for each switch, how long no aiding update
was fused around it.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from enum import Enum

from stereo_rig.core.config import field, non_negative, positive


class Source(str, Enum):
    GPS = "gps"
    DVL = "dvl"
    VISION = "vision"
    INERTIAL = "inertial"


PRIORITY = (Source.GPS, Source.DVL, Source.VISION)
MODES = {"auto": {Source.GPS, Source.DVL, Source.VISION}, "dvl": {Source.GPS, Source.DVL},
         "vision": {Source.GPS, Source.VISION}, "none": set()}



@dataclass(frozen=True)
class AidingConfig:
    """The [aiding] table of configs/nav.toml."""
    surface_depth_m: float = field(0.5, non_negative)
    dvl_min_altitude_m: float = field(0.3, non_negative)     # below: the DVL's blanking range
    dvl_max_altitude_m: float = field(50.0, positive)
    vision_min_inliers: int = field(20, non_negative)
    timeout_s: float = field(1.0, positive)
    timeout_intervals: float = field(2.5, positive)           # or this many of the source's report intervals
    rise_s: float = field(1.0, non_negative)                  # usable this long before it pre-empts a working source


def gps_usable(fix: bool, depth_m: float, config: AidingConfig) -> bool:
    return bool(fix) and depth_m < config.surface_depth_m


def dvl_usable(valid: bool, altitude_m: float | None, config: AidingConfig) -> bool:
    """A DVL report may be fused: valid, and its altitude (when reported) inside the working range."""
    if not valid:
        return False
    if altitude_m is None or not math.isfinite(altitude_m) or altitude_m < 0:
        return True
    return config.dvl_min_altitude_m <= altitude_m <= config.dvl_max_altitude_m


def vision_usable(quality_ok: bool, inliers: int, config: AidingConfig) -> bool:
    return bool(quality_ok) and inliers >= config.vision_min_inliers


class AidingPolicy:
    """The switch. Feed it every GPS, DVL and vision report with `report`, ask `active(t_s)`.
    `timeline` lists (t_s, Source) at each change of the active source, starting with the first call."""

    def __init__(self, config: AidingConfig, allowed: set[Source] | str = "auto"):
        self.config = config
        self.allowed = MODES[allowed] if isinstance(allowed, str) else set(allowed)
        self._usable = {s: False for s in PRIORITY}
        self._since = {s: -math.inf for s in PRIORITY}      # when the source last became usable
        self._last = {s: -math.inf for s in PRIORITY}
        self._interval = {s: 0.0 for s in PRIORITY}
        self._active = Source.INERTIAL
        self.timeline: list[tuple[float, Source]] = []

    def report(self, source: Source, t_s: float, usable: bool) -> None:
        """A report from `source` at t_s, usable or not for aiding."""
        self._expire(t_s)
        if math.isfinite(self._last[source]):
            self._interval[source] = t_s - self._last[source]
        self._last[source] = t_s
        if usable and not self._usable[source]:
            self._since[source] = t_s
        self._usable[source] = bool(usable)
        self.active(t_s)

    def _expire(self, t_s: float) -> None:
        c = self.config
        for s in PRIORITY:
            if self._usable[s] and t_s > self._last[s] + max(c.timeout_s, c.timeout_intervals * self._interval[s]):
                self._usable[s] = False

    def available(self, source: Source, t_s: float) -> bool:
        """Whether `source` is allowed and usable at t_s (its last report usable and not timed out)."""
        self._expire(t_s)
        return source in self.allowed and self._usable[source]

    def active(self, t_s: float) -> Source:
        """The source aiding the filter at t_s (times must not go backwards)."""
        current = self._active
        if current != Source.INERTIAL and not self.available(current, t_s):
            current = Source.INERTIAL                        # a failed source is left at once
        for s in PRIORITY:
            if s == current:
                break
            if self.available(s, t_s) and (current == Source.INERTIAL or t_s - self._since[s] >= self.config.rise_s):
                current = s
                break
        self._active = current
        if not self.timeline or self.timeline[-1][1] != current:
            self.timeline.append((t_s, current))
        return current

    def durations(self, t_end_s: float) -> dict[str, float]:
        """Seconds spent with each source active, up to t_end_s."""
        out = {s.value: 0.0 for s in (*PRIORITY, Source.INERTIAL)}
        for (t0, s), (t1, _) in zip(self.timeline, self.timeline[1:] + [(t_end_s, None)]):
            out[s.value] += max(0.0, t1 - t0)
        return out


AIDS = {s.value for s in PRIORITY}


def switch_delays(timeline, records) -> list[dict]:
    """For each change of the active source after the first: from and to, and `blind_s`, the time between the
    last aiding update (GPS, DVL or vision) fused before the change and the first fused after it (None when
    none follows), with the kinds of those two updates. `timeline`: [(t_s, source name)], `records`: the
    filter's UpdateRecords in time order."""
    fused = [(r.t_s, r.kind) for r in records if r.accepted and r.kind in AIDS]
    times = [t for t, _ in fused]
    out = []
    for (t0, to), (_, frm) in zip(timeline[1:], timeline[:-1]):
        k = bisect.bisect_left(times, t0)
        before = fused[k - 1] if k > 0 else None
        after = fused[k] if k < len(fused) else None
        blind = None if before is None or after is None else after[0] - before[0]
        out.append({"t_s": float(t0), "from": str(frm), "to": str(to),
                    "blind_s": None if blind is None else round(float(blind), 3),
                    "last_before": None if before is None else before[1],
                    "first_after": None if after is None else after[1]})
    return out
