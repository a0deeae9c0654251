"""The magnetometer around an offline run: before the filter, the site's field (site_field.resolve_field) and
the calibration from the dive's turns (mag_calibration.calibrate, applied to the stream); after it, the
measured field against the model (site_field.field_agreement). Everything goes to `NavInput.magnetic` (the
"magnetic" table of TRAJ.nav.json); what needs a person's attention goes to the notes and the log as well.
"""
from __future__ import annotations

import logging
import numpy as np
from scipy.spatial.transform import Rotation

from visnav.nav.filter_config import FilterConfig
from visnav.nav.mag_calibration import calibrate
from visnav.nav.site_field import field_agreement, resolve_field

log = logging.getLogger(__name__)


def prepare(nav_input, config: FilterConfig) -> FilterConfig:
    """The config with the site's declination and inclination resolved; the magnetometer stream of
    `nav_input` calibrated in place when the fit is applied (once: a second call keeps the stream)."""
    t0 = nav_input.start_time_s if nav_input.start_time_s is not None else float(nav_input.streams.imu.t_s[0])
    config, record = resolve_field(config, nav_input.origin_lat_lon, t0, nav_input.origin_from)
    nav_input.magnetic.update(record)
    if "note" in record:
        nav_input.notes.append(record["note"])
        log.warning(record["note"])
    mag = nav_input.streams.mag
    if mag is None or not config.use_mag or "calibration" in nav_input.magnetic:
        return config
    if config.mag_calibration == "off" or any(config.mag_offset):
        nav_input.magnetic["calibration"] = {"applied": False, "reason": "mag_calibration off or mag_offset given"}
        return config
    cal = calibrate(mag.m_b)
    nav_input.magnetic["calibration"] = cal.as_dict()
    if cal.applied:
        mag.m_b = cal.apply(mag.m_b)
    nav_input.notes.append(f"magnetometer calibration ({cal.kind}): {'applied' if cal.applied else 'not applied'}, "
                           f"{cal.reason}")
    return config


def check(nav_input, result) -> None:
    """The measured field against the model's (levelled with the filter's attitude at the nearest output
    sample), into nav_input.magnetic["measured"]; its warnings are logged and noted."""
    mag = nav_input.streams.mag
    if mag is None or len(mag.t_s) == 0:
        return
    k = np.clip(np.searchsorted(result.t_s, mag.t_s), 0, len(result.t_s) - 1)
    R = Rotation.from_quat(result.quat_xyzw[k]).as_matrix()
    measured = field_agreement(mag.m_b, R, nav_input.magnetic.get("model"))
    nav_input.magnetic["measured"] = measured
    for w in measured["warnings"]:
        nav_input.notes.append(w)
        log.warning(w)

