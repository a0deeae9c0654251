"""Settings of `visnav nav`: the [imu], [dvl], [aiding] and [filter] tables of configs/nav.toml."""
from __future__ import annotations

from dataclasses import dataclass, field as dc_field, replace
from pathlib import Path

from stereo_rig.config import ConfigError, field, load_section, read_toml
from visnav.nav.aiding import AidingConfig
from visnav.nav.eskf import DvlErrors, ImuNoise

_positive = (lambda v: v > 0, "positive")
_nonneg = (lambda v: v >= 0, "non-negative")
DEFAULT_PATH = Path(__file__).resolve().parents[2] / "configs" / "nav.toml"


@dataclass(frozen=True)
class FilterConfig:
    """Everything the run needs besides the streams."""
    output_rate_hz: float = field(10.0, *_nonneg)          # 0: one line per IMU sample
    gate_probability: float = field(0.999, lambda v: 0.5 < v < 1, "in (0.5, 1)")
    max_consecutive_rejections: int = field(10, *_nonneg)  # then the next one is fused anyway (0: never)
    init_window_s: float = field(1.0, *_positive)          # mean specific force for roll and pitch
    alignment_s: float = field(5.0, *_nonneg)              # still this long at the start: gyro bias (0: off)
    unknown_velocity_m_s: float = field(0.5, *_positive)   # initial velocity sigma when no aid gives it
    depth_sigma_m: float = field(0.05, *_positive)
    dvl_sigma_m_s: float = field(0.03, *_positive)         # when a report carries no covariance
    dvl_sigma_floor_m_s: float = field(0.003, *_nonneg)    # added to a report's own covariance (white part)
    vision_sigma_floor_m_s: float = field(0.003, *_positive)
    use_mag: bool = True
    mag_sigma_rad: float = field(0.03, *_positive)
    mag_declination_deg: float = 0.0
    # the field's inclination (deg, down positive; from a world magnetic model for the site): with it the field's
    # direction is fused (3 components), without it (NaN) only the tilt-compensated heading
    mag_inclination_deg: float = field(float("nan"), lambda v: not abs(v) > 90, "in [-90, 90] or nan")
    mag_direction_sigma: float = field(0.01, *_positive)   # per component of the unit field vector
    mag_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)   # hard-iron offset, magnetometer units
    gps_sigma_m: float = field(2.0, *_positive)            # correlated error, times the fix's HDOP (1 without)
    gps_correlation_s: float = field(30.0, *_positive)     # correlation time of that error
    gps_white_sigma_m: float = field(0.2, *_positive)      # white part of each fix's error (noise, rounding)
    gps_interval_s: float = field(0.0, *_nonneg)           # fuse at most one fix per interval (0: every fix)
    gravity_m_s2: float = field(0.0, *_nonneg)             # 0: normal gravity at the origin (9.80665 without one)
    earth_rate: bool = True                                # compensate the Earth rate when a latitude is known
    imu: ImuNoise = dc_field(default_factory=ImuNoise)
    dvl: DvlErrors = dc_field(default_factory=DvlErrors)
    aiding: AidingConfig = dc_field(default_factory=AidingConfig)


def load_filter_config(path: str | Path | None = None) -> FilterConfig:
    """The configuration in `path` (default configs/nav.toml; defaults if that file is absent)."""
    if path is None and not DEFAULT_PATH.exists():
        return FilterConfig()
    path = Path(path or DEFAULT_PATH)
    doc = read_toml(path)
    unknown = sorted(set(doc) - {"filter", "imu", "dvl", "aiding"})
    if unknown:
        raise ConfigError(f"{path}: unknown table [{unknown[0]}] (known: [filter], [imu], [dvl], [aiding])")
    cfg = load_section(FilterConfig, doc.get("filter"), f"{path}: [filter]")
    return replace(cfg, imu=load_section(ImuNoise, doc.get("imu"), f"{path}: [imu]"),
                   dvl=load_section(DvlErrors, doc.get("dvl"), f"{path}: [dvl]"),
                   aiding=load_section(AidingConfig, doc.get("aiding"), f"{path}: [aiding]"))
