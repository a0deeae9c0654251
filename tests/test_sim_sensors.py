"""The simulator's vehicle and navigation sensors against independent maths: a flat floor with analytic ray
casting stands in for the world, so every expected value here is computed without the simulator's own code."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from stereo_rig.core.geodesy import ned_to_geodetic
from stereo_rig.dive.gps import parse_sentence
from visnav.sim import nav_files
from visnav.sim.nav_sensors import (DepthConfig, DvlConfig, GpsConfig, ImuConfig, MagConfig, dvl_beams, simulate_depth,
                                    simulate_dvl, simulate_gps, simulate_imu, simulate_mag, without_errors)
from visnav.sim.sonar_scan import SonarConfig, scan_angles
from visnav.sim.vehicle import TrajectoryConfig, plan_path, survey_waypoints

FLOOR_M = 8.0


class FlatFloor:
    """A horizontal floor at depth FLOOR_M (optionally all soft mud), ray-cast analytically."""

    def __init__(self, depth_m=FLOOR_M, soft=False):
        self.depth_m, self.soft = depth_m, soft

    def seabed_depth_m(self, north, east):
        return np.full(np.shape(north), self.depth_m)

    def raycast(self, origins, dirs, max_range_m):
        d = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
        with np.errstate(divide="ignore"):
            t = np.where(d[:, 2] > 0, (self.depth_m - origins[:, 2]) / d[:, 2], np.inf)
        t = np.where(t <= max_range_m, t, np.inf)
        normal = np.where(np.isfinite(t)[:, None], [0.0, 0.0, -1.0], 0.0)
        return t, normal

    def is_soft(self, north, east):
        return np.full(np.shape(north), self.soft)


def make_path(**changes):
    cfg = TrajectoryConfig(**{"line_length_m": 6.0, "line_spacing_m": 2.0, "n_lines": 2, "surface_s": 3.0,
                              "speed_m_s": 0.5, "altitude_m": 2.0, "descent_speed_m_s": 0.5, **changes})
    return cfg, plan_path(cfg, FlatFloor().seabed_depth_m, np.random.default_rng(3))


@pytest.fixture(scope="module")
def path():
    return make_path()[1]


# --- vehicle ------------------------------------------------------------------------------------------------

def test_path_is_consistent_in_position_velocity_and_attitude(path):
    t = np.arange(1.0, path.duration_s - 1.0, 0.01)
    s = path.state(t)
    assert np.abs(np.gradient(s.position_m, t, axis=0) - s.velocity_m_s)[1:-1].max() < 1e-3
    assert np.abs(np.gradient(s.velocity_m_s, t, axis=0) - s.accel_m_s2)[1:-1].max() < 1e-2
    R = s.R_world_body
    W = np.einsum("nji,njk->nik", R[1:-1], (R[2:] - R[:-2]) / 0.02)   # R^T dR/dt = [omega]x
    omega = np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], axis=1)
    assert np.abs(omega - s.omega_rad_s[1:-1]).max() < 1e-3
    assert np.abs(s.omega_rad_s).max() > 0.1          # it does turn


def test_dive_starts_and_ends_at_the_surface_and_surveys_at_the_altitude(path):
    cfg = make_path()[0]
    s = path.state(np.arange(0.0, path.duration_s, 0.1))
    assert s.position_m[0, 2] == pytest.approx(cfg.surface_depth_m, abs=1e-3)
    assert s.position_m[-1, 2] == pytest.approx(cfg.surface_depth_m, abs=1e-3)
    deep = s.position_m[:, 2] > 0.5 * FLOOR_M
    altitude = FLOOR_M - s.position_m[deep, 2]
    assert np.median(altitude) == pytest.approx(cfg.altitude_m, abs=0.02)
    speed = np.linalg.norm(s.velocity_m_s[:, :2], axis=1)
    assert speed.max() == pytest.approx(cfg.speed_m_s, rel=0.05)


def test_stop_at_turns_comes_to_rest_at_every_waypoint():
    cfg, p = make_path(stop_at_turns=True, corner_smoothing_s=0.2, yaw_mode="fixed", return_home=False)
    s = p.state(np.arange(0.0, p.duration_s, 0.02))
    for w in survey_waypoints(cfg)[1:-1]:
        k = np.argmin(np.linalg.norm(s.position_m[:, :2] - w, axis=1))
        assert np.linalg.norm(s.velocity_m_s[k, :2]) < 0.03
    assert np.abs(s.omega_rad_s[:, 2]).max() < 0.05   # fixed heading: no yaw turns


# --- IMU ----------------------------------------------------------------------------------------------------

def strapdown(t, f, w, p0, v0, R0, g=9.81):
    """Integrate specific force and rates (second order) from an initial state: positions, attitudes."""
    p, v, R = [p0], v0.copy(), R0.copy()
    Rs = [R0]
    a_prev = R @ f[0] + [0, 0, g]
    for k in range(len(t) - 1):
        dt = t[k + 1] - t[k]
        R_next = R @ Rotation.from_rotvec(0.5 * (w[k] + w[k + 1]) * dt).as_matrix()
        a_next = R_next @ f[k + 1] + [0, 0, g]
        p.append(p[-1] + v * dt + (2 * a_prev + a_next) / 6 * dt * dt)
        v = v + 0.5 * (a_prev + a_next) * dt
        R, a_prev = R_next, a_next
        Rs.append(R)
    return np.array(p), np.array(Rs)


@pytest.mark.parametrize("mount", [((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)), ((0.3, -0.1, 0.2), (5.0, -3.0, 90.0))])
def test_imu_without_noise_integrates_back_to_the_true_trajectory(path, mount):
    cfg = without_errors(ImuConfig(position_m=mount[0], rotation_rpy_deg=mount[1], rate_hz=200.0))
    t, f, w = simulate_imu(path, cfg, np.random.default_rng(0))
    turn = np.argmax(np.abs(path.state(t).omega_rad_s[:, 2]))     # a window with a turn in it
    sel = slice(turn - 500, turn + 500)                            # 5 s
    s = path.state(t[sel])
    r, R_bs = np.asarray(mount[0]), Rotation.from_euler("ZYX", mount[1][::-1], degrees=True).as_matrix()
    p_true = s.position_m + s.R_world_body @ r
    v0 = s.velocity_m_s[0] + s.R_world_body[0] @ np.cross(s.omega_rad_s[0], r)
    p, R = strapdown(t[sel], f[sel], w[sel], p_true[0], v0, s.R_world_body[0] @ R_bs)
    assert np.abs(p - p_true).max() < 0.005
    E = np.einsum("nji,njk->nik", R, s.R_world_body @ R_bs)
    assert np.degrees(Rotation.from_matrix(E).magnitude()).max() < 0.02


def test_imu_level_at_rest_reads_minus_g_and_noise_matches_its_density():
    _, p = make_path(wobble_deg=0.0)
    cfg = ImuConfig(accel_bias_sigma=0.0, accel_bias_walk=0.0, gyro_bias_sigma=0.0, gyro_bias_walk=0.0)
    t, f, w = simulate_imu(p, cfg, np.random.default_rng(1))
    rest = t < 2.5                                                 # the hold at the surface
    assert np.mean(f[rest, 2]) == pytest.approx(-cfg.gravity_m_s2, abs=0.01)
    assert np.std(f[rest], axis=0) == pytest.approx([cfg.accel_noise_density * np.sqrt(cfg.rate_hz)] * 3, rel=0.15)
    assert np.std(w[rest], axis=0) == pytest.approx([cfg.gyro_noise_density * np.sqrt(cfg.rate_hz)] * 3, rel=0.15)


def test_gyro_bias_is_per_axis_and_walks():
    _, p = make_path(wobble_deg=0.0)
    cfg = without_errors(ImuConfig())
    t, _, w0 = simulate_imu(p, cfg, np.random.default_rng(2))
    biased = ImuConfig(**{**cfg.__dict__, "gyro_bias_rad_s": (0.001, -0.002, 0.003), "gyro_bias_walk": 1e-4})
    _, _, w1 = simulate_imu(p, biased, np.random.default_rng(2))
    drift = w1 - w0
    assert drift[0] == pytest.approx([0.001, -0.002, 0.003])
    step_std = np.std(np.diff(drift, axis=0), axis=0)
    assert step_std == pytest.approx([1e-4 / np.sqrt(cfg.rate_hz)] * 3, rel=0.1)


# --- DVL ----------------------------------------------------------------------------------------------------

def dvl_frame_velocity(path, cfg, t):
    """Velocity of the DVL's mounting point by differentiating its position, in the nominal DVL frame."""
    def point(tt):
        s = path.state(tt)
        return s.position_m + s.R_world_body @ np.asarray(cfg.position_m)
    v_world = (point(t + 1e-4) - point(t - 1e-4)) / 2e-4
    R_wd = path.state(t).R_world_body @ Rotation.from_euler("ZYX", cfg.rotation_rpy_deg[::-1], degrees=True).as_matrix()
    return np.einsum("nji,nj->ni", R_wd, v_world)


def test_dvl_without_noise_reports_the_true_velocity(path):
    cfg = without_errors(DvlConfig(position_m=(-0.1, 0.05, 0.15), rotation_rpy_deg=(0.0, 0.0, 45.0)))
    r = simulate_dvl(FlatFloor(), path, cfg, np.random.default_rng(0))
    assert r.valid.mean() > 0.9
    expected = dvl_frame_velocity(path, cfg, r.t_s[r.valid])
    assert np.abs(r.velocity_m_s[r.valid] - expected).max() < 1e-4
    beams = r.velocity_m_s[r.valid] @ cfg.beam_dirs().T
    assert np.allclose(r.beam_velocity_m_s[r.valid], beams)


def test_dvl_scale_factor_and_misalignment_are_applied_to_the_true_mount(path):
    cfg = DvlConfig(velocity_noise_m_s=0.0, velocity_bias_m_s=0.0, scale_factor=0.02, misalignment_rpy_deg=(0.0, 0.0, 2.0))
    r = simulate_dvl(FlatFloor(), path, cfg, np.random.default_rng(0))
    nominal = dvl_frame_velocity(path, cfg, r.t_s[r.valid])
    fast = np.linalg.norm(nominal[:, :2], axis=1) > 0.3
    ratio = np.linalg.norm(r.velocity_m_s[r.valid][fast], axis=1) / np.linalg.norm(nominal[fast], axis=1)
    assert ratio == pytest.approx(1.02, abs=1e-3)
    turn = np.degrees(np.arctan2(nominal[fast, 1], nominal[fast, 0])
                      - np.arctan2(r.velocity_m_s[r.valid][fast, 1], r.velocity_m_s[r.valid][fast, 0]))
    assert np.median((turn + 180) % 360 - 180) == pytest.approx(2.0, abs=0.05)


@pytest.mark.parametrize("limits", [{"max_altitude_m": 4.0}, {"min_altitude_m": 3.0}])
def test_dvl_reports_are_invalid_exactly_where_the_altitude_leaves_the_range(path, limits):
    cfg = without_errors(DvlConfig(position_m=(0.0, 0.0, 0.15), **limits))
    r = simulate_dvl(FlatFloor(), path, cfg, np.random.default_rng(0))
    s = path.state(r.t_s)
    origin = s.position_m + s.R_world_body @ np.asarray(cfg.position_m)
    dirs_z = np.einsum("nij,kj->nki", s.R_world_body, cfg.beam_dirs())[..., 2]
    vertical = (FLOOR_M - origin[:, 2])[:, None] / dirs_z * np.cos(np.radians(cfg.beam_angle_deg))
    beams_ok = (vertical >= cfg.min_altitude_m) & (vertical <= cfg.max_altitude_m)
    expected = beams_ok.sum(axis=1) >= cfg.min_valid_beams
    assert np.array_equal(r.valid, expected)
    assert r.valid.any() and not r.valid.all()
    assert np.all(r.velocity_m_s[~r.valid] == 0) and np.all(r.altitude_m[~r.valid] == -1)
    altitude = FLOOR_M - origin[:, 2]
    inside = (altitude > cfg.min_altitude_m + 0.05) & (altitude < cfg.max_altitude_m - 0.05)
    outside = (altitude < cfg.min_altitude_m - 0.05) | (altitude > cfg.max_altitude_m + 0.05)
    assert r.valid[inside].all() and not r.valid[outside].any()


def test_dvl_velocity_bias_is_slow_and_of_its_size(path):
    cfg = without_errors(DvlConfig())
    clean = simulate_dvl(FlatFloor(), path, cfg, np.random.default_rng(4))
    biased = simulate_dvl(FlatFloor(), path, DvlConfig(**{**cfg.__dict__, "velocity_bias_m_s": 0.01,
                                                          "velocity_bias_correlation_s": 5.0}),
                          np.random.default_rng(4))
    error = (biased.velocity_m_s - clean.velocity_m_s)[clean.valid]
    assert np.std(error) == pytest.approx(0.01, rel=0.3)
    lag1 = np.corrcoef(error[:-1, 0], error[1:, 0])[0, 1]     # reports 1/15 s apart, correlation time 5 s
    assert lag1 > 0.95


def test_dvl_loses_lock_on_soft_ground_and_pings_slower_while_searching(path):
    cfg = without_errors(DvlConfig())
    soft = simulate_dvl(FlatFloor(soft=True), path, cfg, np.random.default_rng(0))
    assert not soft.valid.any()
    beams = dvl_beams(FlatFloor(soft=True), path.state(soft.t_s[-50:-49]), cfg)
    assert beams.why_no_lock(0) == "4 beams on soft ground"
    assert np.median(np.diff(soft.t_s)) == pytest.approx(1 / cfg.search_rate_hz, rel=0.02)
    hard = simulate_dvl(FlatFloor(), path, cfg, np.random.default_rng(0))
    survey = np.abs(hard.altitude_m - 2.0) < 0.3
    assert np.median(np.diff(hard.t_s)[survey[1:]]) == pytest.approx(1 / cfg.max_rate_hz, rel=0.05)


def test_dvl_messages_are_a50_json_v3_with_host_time(path):
    cfg = DvlConfig(max_altitude_m=4.0)
    r = simulate_dvl(FlatFloor(), path, cfg, np.random.default_rng(0))
    messages = nav_files.dvl_messages(r, 1.7e9, cfg)
    keys = {"type", "time", "vx", "vy", "vz", "fom", "covariance", "altitude", "transducers", "velocity_valid",
            "status", "time_of_validity", "time_of_transmission", "format", "host_time_s"}
    assert all(keys <= set(m) for m in messages)
    assert [m["velocity_valid"] for m in messages] == list(r.valid)
    m = messages[np.flatnonzero(r.valid)[0]]
    assert m["time_of_transmission"] > m["time_of_validity"] and m["host_time_s"] * 1e6 > m["time_of_transmission"]
    assert len(m["transducers"]) == 4 and m["type"] == "velocity"


# --- depth, GPS, magnetometer ---------------------------------------------------------------------------------

def test_depth_without_noise_is_the_sensor_depth(path):
    cfg = without_errors(DepthConfig(position_m=(-0.2, 0.0, 0.1)))
    t, z = simulate_depth(path, cfg, np.random.default_rng(0))
    s = path.state(t)
    assert np.allclose(z, (s.position_m + s.R_world_body @ np.array([-0.2, 0.0, 0.1]))[:, 2], atol=1e-9)
    assert cfg.pressure_pa(np.array([10.0]))[0] == pytest.approx(101325 + 1025 * 9.81 * 10)


def test_gps_fixes_only_at_the_surface_and_its_sentences_parse(path):
    cfg = without_errors(GpsConfig())
    t, p, v, fix = simulate_gps(path, cfg, np.random.default_rng(0))
    assert fix[0] and fix[-1] and not fix.all()
    assert np.array_equal(fix, p[:, 2] <= cfg.max_antenna_depth_m)
    origin = (43.69, 7.29)
    lat, lon = ned_to_geodetic(p[:, 0], p[:, 1], origin)
    for k in (0, int(np.flatnonzero(~fix)[0])):
        gga, rmc = nav_files.gps_sentences(1.7e9 + t[k], lat[k], lon[k], bool(fix[k]), 0.3, 45.0, 10, 0.9)
        a, b = parse_sentence(gga), parse_sentence(rmc)
        assert a["valid"] == b["valid"] == bool(fix[k])
        if fix[k]:
            assert b["lat_deg"] == pytest.approx(lat[k], abs=1e-8) and b["lon_deg"] == pytest.approx(lon[k], abs=1e-8)
    # one metre north and east at the origin, by the WGS84 radii
    lat1, lon1 = ned_to_geodetic(1.0, 1.0, origin)
    assert (lat1 - origin[0]) * 111_132.0 == pytest.approx(1.0, rel=0.01)
    assert (lon1 - origin[1]) * 111_320.0 * np.cos(np.radians(origin[0])) == pytest.approx(1.0, rel=0.01)


def test_magnetometer_gives_the_heading_when_level():
    _, p = make_path(wobble_deg=0.0)
    cfg = without_errors(MagConfig(field_ned_uT=(20.0, 0.0, 40.0)))
    t, m = simulate_mag(p, cfg, np.random.default_rng(0))
    yaw = Rotation.from_matrix(p.state(t).R_world_body).as_euler("ZYX")[:, 0]
    heading = np.arctan2(-m[:, 1], m[:, 0])
    assert np.abs((heading - yaw + np.pi) % (2 * np.pi) - np.pi).max() < 1e-6
    assert np.allclose(np.linalg.norm(m, axis=1), np.hypot(20.0, 40.0))


# --- sonar scanning -------------------------------------------------------------------------------------------

def test_ping360_scans_full_turns_or_sweeps_a_sector():
    full = scan_angles(450, SonarConfig(step_grad=2))
    assert full[0] == 0 and full[199] == 398 and full[200] == 0
    sector = scan_angles(200, SonarConfig(step_grad=5, sector_grad=(380, 20)))
    assert set(sector) <= set(range(380, 400)) | set(range(0, 21))
    assert {380, 20} <= set(sector) and np.all(np.abs(((np.diff(sector) + 200) % 400) - 200) == 5)


def test_magnetometer_sees_the_world_magnetic_model_at_the_origin_by_default():
    """Nice on 1 January 2026: WMM2025 gives declination 3.15 deg, inclination 59.8 deg, 47.1 uT (NOAA's calculator
    agrees); a configured field overrides the model, and without an origin the fixed default applies."""
    from visnav.sim.nav_sensors import DEFAULT_FIELD_NED_UT, site_field_ned_uT

    n, e, d = site_field_ned_uT(MagConfig(), (43.69, 7.29), 1767225600.0)
    assert np.degrees(np.arctan2(e, n)) == pytest.approx(3.15, abs=0.01)
    assert np.degrees(np.arctan2(d, np.hypot(n, e))) == pytest.approx(59.78, abs=0.01)
    assert np.linalg.norm([n, e, d]) == pytest.approx(47.1, abs=0.1)
    assert np.allclose(site_field_ned_uT(MagConfig(field_ned_uT=(20.0, 0.0, 40.0)), (43.69, 7.29), 1767225600.0),
                       (20.0, 0.0, 40.0))
    assert np.allclose(site_field_ned_uT(MagConfig(), (), 1767225600.0), DEFAULT_FIELD_NED_UT)
