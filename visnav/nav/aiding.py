"""The aiding switch: which source corrects the inertial solution, as an explicit state machine.

After Ahmad et al., "A Method for Estimating the Motion of a Marine ROV using an Underwater Vision System"
(../shared/papers/rov-motion-from-vision-sift-svd-ins-aiding.txt, Fig. 6 and section 2.6): GPS while at the
surface, DVL bottom track during the descent and at altitude, the vision velocity once the vehicle is closer
to the seabed than the DVL can measure, and pure inertial (with depth and heading) when nothing is valid.

Priority GPS > DVL > vision > inertial. Each source has a raw usability, decided per report:
- GPS: a fix, and the vehicle shallower than `surface_depth_m`;
- DVL: the report says velocity valid (bottom lock) and its altitude lies in [dvl_min, dvl_max];
- vision: the odometry's quality flag is good and it has at least `vision_min_inliers` inliers;
and becomes unusable `timeout_s` after its last report. A debounced availability follows the raw one only
after it has held for `rise_s` (becoming available) or `fall_s` (becoming unavailable): hysteresis in time,
so a noisy altitude near a threshold does not make the switch chatter. The active source is the available
one of highest priority among the allowed ones. Only reports that are themselves usable are ever fused: an
invalid DVL report is never turned into a zero velocity.
"""
from __future__ import annotations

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
    rise_s: float = field(1.0, non_negative)
    fall_s: float = field(0.5, non_negative)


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


class _Debounced:
    """A boolean that follows its raw input once the input has held for rise_s (to True) or fall_s."""

    def __init__(self, rise_s: float, fall_s: float):
        self.rise_s, self.fall_s = rise_s, fall_s
        self.state = False
        self.raw = False
        self.raw_since = -math.inf

    def set_raw(self, t_s: float, raw: bool) -> None:
        self.advance(t_s)
        if raw != self.raw:
            self.raw, self.raw_since = raw, t_s
            self.advance(t_s)

    def advance(self, t_s: float) -> None:
        if self.raw != self.state and t_s - self.raw_since >= (self.rise_s if self.raw else self.fall_s):
            self.state = self.raw


class AidingPolicy:
    """The switch. Feed it every GPS, DVL and vision report with `report`, ask `active(t_s)`.
    `timeline` lists (t_s, Source) at each change of the active source, starting with the first call."""

    def __init__(self, config: AidingConfig, allowed: set[Source] | str = "auto"):
        self.config = config
        self.allowed = MODES[allowed] if isinstance(allowed, str) else set(allowed)
        self._flags = {s: _Debounced(config.rise_s, config.fall_s) for s in PRIORITY}
        self._last = {s: -math.inf for s in PRIORITY}
        self.timeline: list[tuple[float, Source]] = []

    def report(self, source: Source, t_s: float, usable: bool) -> None:
        """A report from `source` at t_s, usable or not for aiding."""
        self._expire(t_s)
        self._last[source] = t_s
        self._flags[source].set_raw(t_s, usable)
        self.active(t_s)

    def _expire(self, t_s: float) -> None:
        for s, flag in self._flags.items():
            t_out = self._last[s] + self.config.timeout_s
            if flag.raw and t_s > t_out:
                flag.set_raw(t_out, False)
            flag.advance(t_s)

    def available(self, source: Source, t_s: float) -> bool:
        self._expire(t_s)
        return source in self.allowed and self._flags[source].state

    def active(self, t_s: float) -> Source:
        """The source aiding the filter at t_s (times must not go backwards)."""
        self._expire(t_s)
        current = next((s for s in PRIORITY if s in self.allowed and self._flags[s].state), Source.INERTIAL)
        if not self.timeline or self.timeline[-1][1] != current:
            self.timeline.append((t_s, current))
        return current

    def durations(self, t_end_s: float) -> dict[str, float]:
        """Seconds spent with each source active, up to t_end_s."""
        out = {s.value: 0.0 for s in (*PRIORITY, Source.INERTIAL)}
        for (t0, s), (t1, _) in zip(self.timeline, self.timeline[1:] + [(t_end_s, None)]):
            out[s.value] += max(0.0, t1 - t0)
        return out
