"""The site's magnetic field (World Magnetic Model), the magnetometer calibration from the dive's turns, and the
check of the measured field against the model."""
import json
from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from stereo_rig.core.config import ConfigError, load_section
from stereo_rig.core.trajectory import read_tum
from visnav.cli import main
from visnav.nav.filter_config import FilterConfig
from visnav.nav.mag_calibration import calibrate
from visnav.nav.site_field import field_agreement, model_field, resolve_field
from visnav.nav.synthetic import Motion, SensorGrade, simulate, write_dive

NICE = (43.69, 7.29)
JAN_2026 = 1767225600.0


def test_auto_takes_the_model_at_the_origin_a_number_overrides_and_no_origin_is_said():
    config, record = resolve_field(FilterConfig(), NICE, JAN_2026, "first GPS fix")
    assert config.mag_declination_deg == pytest.approx(3.146, abs=0.01)        # WMM2025, as NOAA's calculator
    assert config.mag_inclination_deg == pytest.approx(59.78, abs=0.01)
    assert record["mag_declination_deg"]["source"] == "WMM-2025 at the first GPS fix"
    config, record = resolve_field(replace(FilterConfig(), mag_declination_deg=1.0), NICE, JAN_2026)
    assert config.mag_declination_deg == 1.0 and record["mag_declination_deg"]["source"] == "configured"
    assert config.mag_inclination_deg == pytest.approx(59.78, abs=0.01)
    config, record = resolve_field(FilterConfig(), None, JAN_2026)
    assert config.mag_declination_deg == "auto" and record["mag_inclination_deg"]["value"] is None
    assert "magnetometer-relative" in record["note"]
    assert model_field(*NICE, 1.0e9) is None                                    # 2001: no WMM for it


def test_the_date_picks_the_model():
    site = model_field(45.5, -73.6, 1457229350.0)         # Montreal, March 2016 (the SONIA pool run's date)
    assert site.model == "WMM-2015v2" and site.declination_deg == pytest.approx(-14.5, abs=0.1)


@pytest.mark.parametrize("key, value", [("mag_declination_deg", "north"), ("mag_inclination_deg", 95.0),
                                         ("mag_calibration", "sometimes")])
def test_bad_field_settings_name_the_key(key, value):
    with pytest.raises(ConfigError, match=key):
        load_section(FilterConfig, {key: value}, "nav.toml: [filter]")


def _turning(n, tilt_deg, rng):
    yaw = np.linspace(0, 4 * np.pi, n)
    tilt = np.radians(tilt_deg) * np.stack([np.sin(yaw * 1.7), np.cos(yaw * 0.9)], 1)
    return Rotation.from_euler("ZYX", np.stack([yaw, tilt[:, 0], tilt[:, 1]], 1)).as_matrix()


def test_calibration_recovers_hard_and_soft_iron_from_rolls_pitches_and_turns():
    rng = np.random.default_rng(1)
    R_nb = _turning(3000, 70.0, rng)          # a calibration dance: rolls and pitches to 70 deg, two turns
    h_n = np.array([23.7, 1.3, 40.7])
    S = np.array([[1.08, 0.03, -0.02], [0.03, 0.95, 0.01], [-0.02, 0.01, 1.0]])
    b = np.array([5.0, -3.0, 2.0])
    m = np.einsum("ij,njk,k->ni", S, R_nb.transpose(0, 2, 1), h_n) + b + rng.normal(0, 0.1, (3000, 3))
    cal = calibrate(m)
    assert cal.applied and cal.kind == "3d"
    assert np.allclose(cal.offset, b, atol=0.25)
    assert cal.spread_before > 0.04 and cal.spread_after < 0.005
    m_cal = cal.apply(m)
    # the calibrated field keeps the angle between samples: the soft iron is undone up to a scale
    u = m_cal / np.linalg.norm(m_cal, axis=1, keepdims=True)
    true = np.einsum("njk,k->nj", R_nb.transpose(0, 2, 1), h_n)
    true /= np.linalg.norm(true, axis=1, keepdims=True)
    angle = np.degrees(np.arccos(np.clip(np.einsum("ni,ni->n", u, true), -1, 1)))
    assert np.median(angle) < 1.0


def test_turns_about_the_vertical_only_give_a_horizontal_calibration_and_few_headings_none():
    rng = np.random.default_rng(2)
    R_nb = _turning(2000, 1.0, rng)
    m = np.einsum("njk,k->nj", R_nb.transpose(0, 2, 1), [20.0, 0.0, 40.0]) + [4.0, -2.0, 1.0] \
        + rng.normal(0, 0.05, (2000, 3))
    cal = calibrate(m)
    assert cal.applied and cal.kind == "2d"
    assert np.allclose(cal.offset, [4.0, -2.0, 0.0], atol=0.2)                 # z is not observable
    few = calibrate(m[:150])                                                    # 0.3 turn
    assert not few.applied and "heading" in few.reason


def test_the_measured_field_is_checked_against_the_model():
    R_nb = _turning(500, 10.0, np.random.default_rng(3))
    site = model_field(*NICE, JAN_2026).as_dict()
    true = np.radians(site["inclination_deg"])
    m_good = np.einsum("njk,k->nj", R_nb.transpose(0, 2, 1), 47.1 * np.array([np.cos(true), 0.0, np.sin(true)]))
    ok = field_agreement(m_good, R_nb, site)
    assert ok["warnings"] == [] and ok["inclination_minus_model_deg"] == pytest.approx(0.0, abs=0.01)
    steel = np.radians(site["inclination_deg"] + 12.0)
    m_bad = np.einsum("njk,k->nj", R_nb.transpose(0, 2, 1), 60.0 * np.array([np.cos(steel), 0.0, np.sin(steel)]))
    bad = field_agreement(m_bad, R_nb, site)
    assert len(bad["warnings"]) == 2 and "inclination" in bad["warnings"][0] and "uT" in bad["warnings"][1]


def _surface_dive(tmp_path, hard_iron=(0.0, 0.0, 0.0)):
    """20 s at the surface (GPS: the origin) then down to 4 m, turning a full circle and back, in Nice's field."""
    t = np.linspace(0, 80, 17)
    down = np.clip((t - 20) / 20, 0, 1) * 4.0
    yaw = np.radians(200.0) * np.sin(np.pi * t / 80.0) ** 2
    motion = Motion(t, np.stack([0.3 * t, 0.1 * t, down], 1), np.stack([0 * t, 0 * t, yaw], 1), degree=3)
    field_ned = np.asarray(model_field(*NICE, JAN_2026).ned_nT) / 1000.0
    run = simulate(motion, 10.0, SensorGrade(gps_sigma_m=0.5), seed=6, t_start_s=JAN_2026, field_ned=field_ned,
                   sensors=("dvl", "depth", "mag", "gps"), mag_hard_iron=hard_iron)
    return run, write_dive(run, tmp_path / "dive", vision_csv=None, origin_lat_lon=NICE)


def _yaw_error_deg(out, run) -> float:
    traj = read_tum(out)
    k = np.searchsorted(run.truth_t_s, traj.t_s).clip(0, len(run.truth_t_s) - 1)
    d = Rotation.from_matrix(run.truth_R_nb[k]).inv() * Rotation.from_quat(traj.quat_xyzw)
    return float(np.degrees(np.median(np.abs(d.as_euler("ZYX")[:, 0]))))


def test_the_default_finds_the_sites_field_and_reports_it(tmp_path):
    run, folder = _surface_dive(tmp_path, hard_iron=(6.0, -4.0, 0.0))
    assert main(["nav", str(folder), "--out", str(tmp_path / "auto.tum")]) == 0
    magnetic = json.loads((tmp_path / "auto.nav.json").read_text())["magnetic"]
    assert magnetic["mag_declination_deg"]["value"] == pytest.approx(3.15, abs=0.01)
    assert "at the first GPS fix" in magnetic["mag_inclination_deg"]["source"]
    assert magnetic["calibration"]["applied"] and magnetic["measured"]["warnings"] == []
    assert np.allclose(magnetic["calibration"]["offset"][:2], [6.0, -4.0], atol=0.5)
    assert _yaw_error_deg(tmp_path / "auto.tum", run) < 0.5
    zero = tmp_path / "zero.toml"
    zero.write_text('[filter]\nmag_declination_deg = 0.0\nmag_calibration = "off"\n')
    assert main(["nav", str(folder), "--out", str(tmp_path / "zero.tum"), "--config", str(zero)]) == 0
    assert _yaw_error_deg(tmp_path / "zero.tum", run) > 2.0         # declination 0 at a 3.15-degree site


def test_the_optional_field_check_refuses_samples_bent_by_iron():
    """A stretch where the field is bent (its inclination 15 deg off, as near steel): with the check on, those
    samples are not fused and the heading stays on the gyro; with it off (the default) they pull the heading."""
    from visnav.nav.navigate import navigate
    from visnav.nav.synthetic import matched_config, transect_motion

    field_ned = np.asarray(model_field(*NICE, JAN_2026).ned_nT) / 1000.0
    run = simulate(transect_motion(length_m=40.0, low_share=0.0), 20.0, seed=8, t_start_s=JAN_2026,
                   field_ned=field_ned, sensors=("dvl", "depth", "mag"))
    mag = run.streams.mag
    bent = (mag.t_s - mag.t_s[0] > 30) & (mag.t_s - mag.t_s[0] < 50)
    mag.m_b[bent] = Rotation.from_euler("y", 15, degrees=True).apply(mag.m_b[bent])
    base = matched_config(mag_declination_deg=3.146, mag_inclination_deg=59.78)
    on = navigate(run.streams, run.mounts, replace(base, mag_max_magnitude_error=0.05,
                                                     mag_max_inclination_error_deg=3.0))
    off = navigate(run.streams, run.mounts, base)
    assert on.rejected["mag_disturbed"] >= 0.9 * bent.sum() and "mag_disturbed" not in off.rejected

    def yaw_error(res):                         # largest over the bent stretch and the 10 s after it
        k = np.searchsorted(run.truth_t_s, res.t_s).clip(0, len(run.truth_t_s) - 1)
        d = Rotation.from_matrix(run.truth_R_nb[k]).inv() * Rotation.from_quat(res.quat_xyzw)
        inside = (res.t_s - res.t_s[0] > 30) & (res.t_s - res.t_s[0] < 60)
        return np.degrees(np.abs(d.as_euler("ZYX")[inside, 0])).max()
    assert yaw_error(on) < 0.5 and yaw_error(off) > 2.0
