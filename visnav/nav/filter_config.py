"""Settings of `visnav nav`: the [imu], [dvl], [aiding] and [filter] tables of configs/nav.toml."""
from __future__ import annotations

from dataclasses import dataclass, field as dc_field, replace
from pathlib import Path
import math
from typing import Literal, NamedTuple

from stereo_rig.core.config import ConfigError, field, load_section, non_negative, positive, read_toml
from stereo_rig.core.config_files import configs_dir
from stereo_rig.dive.gps import ESTIMATED_FIX
from visnav.nav.aiding import AidingConfig
from visnav.nav.eskf import DvlErrors, ImuNoise

DEFAULT_PATH = configs_dir() / "nav.toml"


def _auto_or(lo: float, hi: float, nan_ok: bool = False):
    """A check: "auto", or a number in [lo, hi] (or NaN when `nan_ok`)."""
    def check(v) -> bool:
        if v == "auto":
            return True
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            return False
        return (nan_ok and math.isnan(v)) or lo <= v <= hi
    return check


class GpsFixModel(NamedTuple):
    """The error of one kind of fix, per unit HDOP: its correlated part (m, the filter's GPS error state; 0:
    none) and its white part (m), one sigma per horizontal axis."""
    kind: str
    sigma_m: float
    white_sigma_m: float


@dataclass(frozen=True)
class FilterConfig:
    """Everything the run needs besides the streams."""
    output_rate_hz: float = field(10.0, non_negative)          # 0: one line per IMU sample
    gate_probability: float = field(0.999, lambda v: 0.5 < v < 1, "in (0.5, 1)")
    max_consecutive_rejections: int = field(10, non_negative)  # then a reset and the next one fused (0: never)
    init_window_s: float = field(1.0, positive)          # mean specific force for roll and pitch
    alignment_s: float = field(5.0, non_negative)              # still this long at the start: gyro bias (0: off)
    unknown_velocity_m_s: float = field(0.5, positive)   # initial velocity sigma when no aid gives it
    # horizontal start position sigma when GPS fixes come later in the dive but none at its start: where the
    # start lies among them is not known (without any fix the start defines the horizontal frame)
    unknown_position_m: float = field(1000.0, positive)
    depth_sigma_m: float = field(0.05, positive)
    dvl_sigma_m_s: float = field(0.03, positive)         # when a report carries no covariance
    dvl_sigma_floor_m_s: float = field(0.003, non_negative)    # added to a report's own covariance (white part)
    vision_sigma_floor_m_s: float = field(0.003, positive)
    use_mag: bool = True
    mag_sigma_rad: float = field(0.03, positive)
    # the site's declination (deg, east positive): "auto" from the world magnetic model at the dive's origin and
    # date (visnav.nav.site_field; 0, magnetometer-relative heading, without an origin), or a number
    mag_declination_deg: float | str = field("auto", _auto_or(-180, 180), 'a number in [-180, 180] or "auto"')
    # the field's inclination (deg, down positive): "auto" from the model as above, or a number: with it the
    # field's direction is fused (3 components), without it (NaN, or "auto" without an origin) only the
    # tilt-compensated heading
    mag_inclination_deg: float | str = field("auto", _auto_or(-90, 90, True), 'in [-90, 90], nan or "auto"')
    # hard and soft iron from the dive's own turns (visnav.nav.mag_calibration), unless mag_offset is given
    mag_calibration: Literal["auto", "off"] = "auto"
    mag_direction_sigma: float = field(0.01, positive)   # per component of the unit field vector
    mag_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)   # hard-iron offset, magnetometer units
    # a sample whose magnitude (against the stream's median) or inclination (against the site's) is off by more
    # is not fused ("mag_disturbed"): iron nearby bends the field, and its heading with it. 0: no check (the
    # default: on the SONIA pool run the check, at 0.05 and 3 deg, set the track 6 m off the team's own path)
    mag_max_magnitude_error: float = field(0.0, non_negative)          # relative, e.g. 0.05
    mag_max_inclination_error_deg: float = field(0.0, non_negative)    # e.g. 3.0
    # the autopilot's heading (nav/attitude.csv, an imported log's) instead of the magnetometer when the dive has
    # one: the autopilot has calibrated its compass and learnt the vehicle's own field, which raw logs do not give
    use_attitude: bool = True
    attitude_heading_sigma_rad: float = field(0.035, positive)
    # GPS fixes by their GGA quality (1 autonomous, also RMC and unknown qualities; 2 DGPS/SBAS; 5 RTK float;
    # 4 RTK fixed; 6, dead reckoning, is not used): correlated part (the filter's GPS error state) and white part
    # of the error, m, both times the fix's HDOP (1 without)
    gps_sigma_m: float = field(2.0, positive)            # autonomous: correlated
    gps_white_sigma_m: float = field(0.2, positive)      # autonomous: white (noise, rounding)
    gps_dgps_sigma_m: float = field(0.5, non_negative)
    gps_dgps_white_sigma_m: float = field(0.1, positive)
    gps_rtk_float_sigma_m: float = field(0.2, non_negative)
    gps_rtk_float_white_sigma_m: float = field(0.05, positive)
    gps_rtk_fixed_sigma_m: float = field(0.0, non_negative)
    gps_rtk_fixed_white_sigma_m: float = field(0.02, positive)
    gps_correlation_s: float = field(30.0, positive)     # correlation time of the correlated parts
    gps_interval_s: float = field(0.0, non_negative)           # fuse at most one fix per interval (0: every fix)
    gravity_m_s2: float = field(0.0, non_negative)             # 0: normal gravity at the origin (9.80665 without one)
    earth_rate: bool = True                                # compensate the Earth rate when a latitude is known
    imu: ImuNoise = dc_field(default_factory=ImuNoise)
    dvl: DvlErrors = dc_field(default_factory=DvlErrors)
    aiding: AidingConfig = dc_field(default_factory=AidingConfig)

    def gps_fix_model(self, quality: int) -> GpsFixModel | None:
        """The error model of a fix of GGA `quality` (per unit HDOP); None for an estimated (dead-reckoning)
        position, which is not a fix."""
        if quality == ESTIMATED_FIX:
            return None
        models = {2: GpsFixModel("dgps", self.gps_dgps_sigma_m, self.gps_dgps_white_sigma_m),
                  4: GpsFixModel("rtk_fixed", self.gps_rtk_fixed_sigma_m, self.gps_rtk_fixed_white_sigma_m),
                  5: GpsFixModel("rtk_float", self.gps_rtk_float_sigma_m, self.gps_rtk_float_white_sigma_m)}
        return models.get(quality, GpsFixModel("autonomous", self.gps_sigma_m, self.gps_white_sigma_m))


def load_filter_config(path: str | Path | None = None) -> FilterConfig:
    """The configuration in `path` (default configs/nav.toml)."""
    path = Path(path or DEFAULT_PATH)
    doc = read_toml(path)
    unknown = sorted(set(doc) - {"filter", "imu", "dvl", "aiding"})
    if unknown:
        raise ConfigError(f"{path}: unknown table [{unknown[0]}] (known: [filter], [imu], [dvl], [aiding])")
    cfg = load_section(FilterConfig, doc.get("filter"), f"{path}: [filter]")
    return replace(cfg, imu=load_section(ImuNoise, doc.get("imu"), f"{path}: [imu]"),
                   dvl=load_section(DvlErrors, doc.get("dvl"), f"{path}: [dvl]"),
                   aiding=load_section(AidingConfig, doc.get("aiding"), f"{path}: [aiding]"))
