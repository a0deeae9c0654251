"""GPS fix quality (GGA field 6): NMEA at cm precision, the filter's error model chosen by quality, dead-reckoned
positions refused and counted, an RTK start good to cm, autonomous fixes after RTK ones."""
import json

import numpy as np
import pytest

from stereo_rig.core.config import ConfigError, load_section
from stereo_rig.core.geodesy import geodetic_to_ned, ned_to_geodetic
from stereo_rig.dive.gps import gga_sentence, nmea_checksum, parse_sentence, read_gps_nmea
from stereo_rig.core.trajectory import read_tum
from visnav.cli import main
from visnav.nav.filter_config import load_filter_config
from visnav.nav.navigate import navigate
from visnav.nav.streams import GpsStream
from visnav.nav.synthetic import Motion, SensorGrade, matched_config, simulate, write_dive
from visnav.sim import nav_files
from visnav.sim.nav_sensors import GpsConfig

ORIGIN = (43.69, 7.29)


def _error_m(lat, lon, lat_ref, lon_ref) -> float:
    return float(np.linalg.norm(geodetic_to_ned(lat, lon, (lat_ref, lon_ref))))


@pytest.mark.parametrize("lat, lon", [(43.6900001, 7.2900001), (-33.4567891, -70.6543219),
                                      (12.99999999999, 179.999999999), (0.0000001, -0.0000001)])
def test_gga_round_trip_at_cm_precision(lat, lon):
    fine = parse_sentence(gga_sentence(0.0, lat, lon, quality=4, minute_decimals=7))
    assert fine["quality"] == 4 and fine["valid"]
    assert _error_m(fine["lat_deg"], fine["lon_deg"], lat, lon) < 0.001          # 0.0000001 minute: 0.2 mm
    coarse = parse_sentence(gga_sentence(0.0, lat, lon, minute_decimals=4))
    assert _error_m(coarse["lat_deg"], coarse["lon_deg"], lat, lon) < 0.19      # what a consumer receiver writes


def test_parser_reads_any_number_of_decimals():
    for minutes in ("07.038", "07.0380000000", "07"):
        body = f"GPGGA,123519,48{minutes},N,01131.000,E,5,08,0.9,545.4,M,46.9,M,,"
        fields = parse_sentence(f"${body}*{nmea_checksum(body):02X}")
        assert fields["lat_deg"] == pytest.approx(48 + float(minutes) / 60, abs=1e-12) and fields["quality"] == 5


def test_simulated_receiver_writes_its_quality_and_precision(tmp_path):
    north, east = np.array([0.0, 1.234, -5.678]), np.array([0.0, 2.345, 6.789])
    lat, lon = ned_to_geodetic(north, east, ORIGIN)
    t = 1.7e9 + np.arange(3.0)
    nav_files.write_nmea(tmp_path / "gps.nmea", t, np.stack([north, east, np.zeros(3)], 1), np.zeros((3, 3)),
                         np.ones(3, bool), ORIGIN, 12, 0.7, quality=4, minute_decimals=7)
    log = read_gps_nmea(tmp_path / "gps.nmea")
    gga = [f for f in log.fixes if f.kind == "GGA"]
    rmc = [f for f in log.fixes if f.kind == "RMC"]
    assert [f.quality for f in gga] == [4, 4, 4] and [f.quality for f in rmc] == [1, 1, 1]   # RMC: autonomous
    for f, a, b in zip(gga, lat, lon):
        assert _error_m(f.lat_deg, f.lon_deg, a, b) < 0.001
    assert load_section(GpsConfig, {}, "s: [gps]").fix_quality == 1        # the default stays the consumer GPS
    with pytest.raises(ConfigError, match="minute_decimals"):
        load_section(GpsConfig, {"fix_quality": 4, "minute_decimals": 4}, "s: [gps]")
    with pytest.raises(ConfigError, match="fix_quality"):
        load_section(GpsConfig, {"fix_quality": 6}, "s: [gps]")


def test_error_model_is_chosen_by_quality(tmp_path):
    path = tmp_path / "nav.toml"
    path.write_text("[filter]\ngps_sigma_m = 1.5\ngps_rtk_fixed_white_sigma_m = 0.01\ngps_dgps_sigma_m = 0.4\n")
    cfg = load_filter_config(path)
    kinds = {q: cfg.gps_fix_model(q) for q in range(9)}
    assert kinds[4] == ("rtk_fixed", 0.0, 0.01) and kinds[2] == ("dgps", 0.4, cfg.gps_dgps_white_sigma_m)
    assert kinds[5].kind == "rtk_float" and kinds[6] is None
    assert all(kinds[q] == ("autonomous", 1.5, cfg.gps_white_sigma_m) for q in (1, 3, 7, 8))
    path.write_text("[filter]\ngps_rtk_sigma_m = 0.1\n")
    with pytest.raises(ConfigError, match="gps_rtk_sigma_m"):
        load_filter_config(path)


@pytest.fixture(scope="module")
def surface_run():
    """15 s at the surface (GPS fixes), then down to 3 m: IMU, DVL, depth, magnetometer."""
    t = np.linspace(0, 36, 10)
    down = np.clip((t - 16) / 12, 0, 1) * 3.0
    motion = Motion(t, np.stack([0.3 * t, 0.1 * t, down], 1), np.zeros((10, 3)), degree=3)
    return simulate(motion, 10.0, SensorGrade(), seed=6, sensors=("dvl", "depth", "mag", "gps"))


def _antenna(run, t_s):
    k = np.searchsorted(run.truth_t_s, t_s - 1e-6)
    return (run.truth_p_n[k] + run.truth_R_nb[k] @ run.mounts["gps"].l_b)[:, :2]


def _with_fixes(run, quality, error_m, sigma_m=1.5):
    """The run's streams with GPS fixes of GGA `quality` (per fix or one for all) erring by `error_m` (K, 2)."""
    from dataclasses import replace
    gps = run.streams.gps
    n = len(gps.t_s)
    fixes = GpsStream(gps.t_s, _antenna(run, gps.t_s) + error_m, gps.fix, np.full(n, sigma_m),
                      np.broadcast_to(quality, n).astype(int))
    return replace(run.streams, gps=fixes)


def _white(seed, n, sigma_m=0.02):
    return np.random.default_rng(seed).normal(0, sigma_m, (n, 2))


def _error_at_last_fix(run, res):
    gps = run.streams.gps
    t_last = gps.t_s[np.flatnonzero(gps.fix)[-1]]
    k = int(np.argmin(np.abs(res.t_s - t_last)))
    j = np.searchsorted(run.truth_t_s, res.t_s[k] - 1e-6)
    return float(np.linalg.norm(res.p_n[k, :2] - run.truth_p_n[j, :2])), float(np.hypot(*res.sigma[k, :2]))


def test_rtk_start_is_good_to_cm_and_sigma_follows_the_quality(surface_run):
    cfg = matched_config()
    rng = np.random.default_rng(1)
    n = len(surface_run.streams.gps.t_s)
    start_sigma = {}
    for quality in (4, 2, 1):
        model = cfg.gps_fix_model(quality)     # fixes erring as the model says: a constant and a white part
        error = rng.normal(0, model.sigma_m, 2) + rng.normal(0, model.white_sigma_m, (n, 2))
        res = navigate(_with_fixes(surface_run, quality, error), surface_run.mounts, cfg)
        start_sigma[quality] = res.sigma[0, 0]
        assert start_sigma[quality] == pytest.approx(np.hypot(model.sigma_m, model.white_sigma_m), rel=0.05)
        assert res.accepted.get("gps", 0) >= 10
        if quality == 4:
            err, sigma = _error_at_last_fix(surface_run, res)
            assert err < 0.05 and sigma < 0.05                     # cm at the dive's start
    assert start_sigma[4] < start_sigma[2] < start_sigma[1]


def test_autonomous_fixes_after_rtk_do_not_pull_the_position(surface_run):
    """RTK fixed for the first 8 s, then autonomous fixes 2.2 m off (a consumer receiver's correlated error):
    the autonomous error goes into the GPS error state, restarted for the new kind, not into the position."""
    cfg = matched_config()
    gps = surface_run.streams.gps
    rtk = gps.t_s < gps.t_s[0] + 8.0
    error = np.where(rtk[:, None], 0.0, [2.0, -1.0]) + _white(2, len(rtk))
    res = navigate(_with_fixes(surface_run, np.where(rtk, 4, 1), error), surface_run.mounts, cfg)
    err, _ = _error_at_last_fix(surface_run, res)
    assert err < 0.1 and res.accepted["gps"] >= 12


def test_dgps_after_autonomous_fixes_is_not_tied_to_their_error(surface_run):
    """Autonomous fixes 2.2 m off for 8 s, then DGPS fixes without a correlated error: the DGPS fixes share
    the GPS error state only after its restart, so the autonomous error is not carried into them (shared
    without a restart, the run ends 0.9 m off with a sigma of 0.3 m)."""
    cfg = matched_config()
    gps = surface_run.streams.gps
    autonomous = gps.t_s < gps.t_s[0] + 8.0
    error = np.where(autonomous[:, None], [2.0, -1.0], 0.0) + _white(1, len(autonomous), 0.05)
    res = navigate(_with_fixes(surface_run, np.where(autonomous, 1, 2), error), surface_run.mounts, cfg)
    err, sigma = _error_at_last_fix(surface_run, res)
    assert err < 0.4 and err < 2 * sigma


def test_rtk_fixes_after_autonomous_ones_set_the_position_to_cm(surface_run):
    """Autonomous fixes 2.2 m off for the first 6 s (the start too), then RTK fixed: the RTK fixes are not
    explained away by the GPS error state."""
    cfg = matched_config()
    gps = surface_run.streams.gps
    autonomous = gps.t_s < gps.t_s[0] + 6.0
    error = np.where(autonomous[:, None], [2.0, -1.0], 0.0) + _white(3, len(autonomous))
    res = navigate(_with_fixes(surface_run, np.where(autonomous, 1, 4), error), surface_run.mounts, cfg)
    err, sigma = _error_at_last_fix(surface_run, res)
    assert err < 0.05 and sigma < 0.05


def test_dead_reckoned_fixes_are_refused_and_counted(surface_run, tmp_path):
    """Through the reader: RTK fixed at the surface but for 4 epochs of GGA quality 6 (estimated, dead
    reckoning), 3 m off. Those are counted as rejected and never fused; the position stays at cm."""
    folder = write_dive(surface_run, tmp_path / "dive", vision_csv=None)
    gps = surface_run.streams.gps
    ne = _antenna(surface_run, gps.t_s)
    estimated = (gps.t_s >= gps.t_s[0] + 5) & (gps.t_s < gps.t_s[0] + 9)
    with (folder / "nav/gps.nmea").open("w") as f:
        for k, (t, fix) in enumerate(zip(gps.t_s, gps.fix)):
            lat, lon = ned_to_geodetic(ne[k, 0] + 3.0 * estimated[k], ne[k, 1], ORIGIN)
            quality = 0 if not fix else 6 if estimated[k] else 4
            f.write(f"{t:.6f},{gga_sentence(float(t), lat, lon, quality=quality, minute_decimals=7)}\n")
    out = tmp_path / "nav.tum"
    assert main(["nav", str(folder), "--out", str(out)]) == 0
    summary = json.loads((tmp_path / "nav.nav.json").read_text())
    assert summary["rejected_updates"]["gps_estimated"] == 4 and "gps" not in summary["rejected_updates"]
    assert summary["accepted_updates"]["gps"] >= 10
    traj, truth = read_tum(out), surface_run.truth_p_n - np.append(ne[0], 0.0)   # the origin is the first fix
    t_last = gps.t_s[np.flatnonzero(gps.fix)[-1]]
    k = int(np.argmin(np.abs(traj.t_s - t_last)))
    j = np.searchsorted(surface_run.truth_t_s, traj.t_s[k] - 1e-6)
    assert np.linalg.norm(traj.position_m[k, :2] - truth[j, :2]) < 0.05


def test_first_fix_after_the_start_places_an_unknown_start(surface_run):
    """No fix for the first 6 s, then RTK fixes in a frame 40 m north of the start: the start position is
    unknown among the fixes (not held at the origin), so the first fix is taken, none is rejected or reset,
    and the position ends at cm in the fixes' frame."""
    from dataclasses import replace
    cfg = matched_config()
    run = surface_run
    gps = run.streams.gps
    late = replace(_with_fixes(run, 4, np.array([40.0, 0.0]) + _white(4, len(gps.t_s))).gps,
                   fix=gps.fix & (gps.t_s > gps.t_s[0] + 6.0))
    res = navigate(replace(run.streams, gps=late), run.mounts, cfg)
    assert "gps" not in res.rejected and "gps" not in res.resets and res.accepted["gps"] >= 5
    assert any("start position is unknown" in n for n in res.notes)
    t_last = gps.t_s[np.flatnonzero(late.fix)[-1]]
    k = int(np.argmin(np.abs(res.t_s - t_last)))
    j = np.searchsorted(run.truth_t_s, res.t_s[k] - 1e-6)
    assert np.linalg.norm(res.p_n[k, :2] - (run.truth_p_n[j, :2] + [40.0, 0.0])) < 0.05
    assert res.sigma[0, 0] > 100                                    # honest before the first fix
