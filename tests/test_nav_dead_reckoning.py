"""Navigation of a log whose IMU is too slow for strapdown: dead reckoning on the autopilot's attitude."""
import math

import numpy as np
import pytest

from visnav.nav.filter_config import FilterConfig
from visnav.nav.navigate import NavInputError
from visnav.nav.run import NavInput, navigate_input
from visnav.nav.streams import AttitudeStream, GpsStream, ImuStream, ScalarStream, Streams, VelocityStream


def _streams(seconds=20.0, yaw_deg=90.0, imu_hz=2.0, dvl_valid=True):
    t0 = 1.7e9
    t_imu = t0 + np.arange(0, seconds, 1 / imu_hz)
    imu = ImuStream(t_imu, np.tile([0, 0, -9.81], (len(t_imu), 1)), np.zeros((len(t_imu), 3)))
    t_att = t0 + np.arange(0, seconds, 0.05)
    att = AttitudeStream(t_att, np.tile([0, 0, math.radians(yaw_deg)], (len(t_att), 1)))
    t_dvl = t0 + np.arange(0, seconds, 0.2)
    n = len(t_dvl)
    dvl = VelocityStream(t_dvl, np.tile([0.5, 0, 0], (n, 1)), np.tile(np.eye(3) * 0.01 ** 2, (n, 1, 1)),
                         np.full(n, dvl_valid), np.full(n, 2.0))
    depth = ScalarStream(t_att, np.full(len(t_att), 10.0))
    return Streams(imu, dvl=dvl, depth=depth, attitude=att)


def test_a_slow_imu_dead_reckons_the_velocity_along_the_autopilots_heading():
    streams = _streams()
    result = navigate_input(NavInput(streams, {}), FilterConfig(), "auto")
    end = result.p_n[-1]
    # heading east at 0.5 m/s from the DVL's first report (the switch leaves inertial at once)
    assert end[1] == pytest.approx(0.5 * (result.t_s[-1] - result.t_s[0]), abs=0.3)
    assert abs(end[0]) < 0.05 and end[2] == pytest.approx(10.0)
    assert result.durations_s["dvl"] > 19 and np.all(np.isnan(result.sigma[:, 3:]))
    assert result.sigma[-1, 0] > result.sigma[20, 0]                 # the position's uncertainty grows
    assert any("dead reckoning on the autopilot's attitude" in n for n in result.notes)


def test_without_a_velocity_the_position_stands_still_and_its_sigma_grows_faster():
    moving = navigate_input(NavInput(_streams(), {}), FilterConfig(), "auto")
    lost = navigate_input(NavInput(_streams(dvl_valid=False), {}), FilterConfig(), "auto")
    assert np.allclose(lost.p_n[:, :2], 0.0)
    assert lost.sigma[-1, 0] > 5 * moving.sigma[-1, 0]


def test_a_gps_fix_at_the_surface_pulls_the_position():
    streams = _streams()
    streams.depth = ScalarStream(streams.depth.t_s, np.zeros(len(streams.depth.t_s)))
    t = streams.attitude.t_s[0] + np.arange(0, 20, 1.0)
    streams.gps = GpsStream(t, np.tile([100.0, 0.0], (len(t), 1)), np.ones(len(t), bool), np.full(len(t), 2.0))
    result = navigate_input(NavInput(streams, {}), FilterConfig(), "auto")
    assert result.p_n[-1, 0] == pytest.approx(100.0, abs=3.0) and result.accepted["gps"] > 10


def test_a_slow_imu_without_an_attitude_is_refused_with_the_reason():
    streams = _streams()
    streams.attitude = None
    with pytest.raises(NavInputError, match=r"IMU runs at 2.0 Hz, too slow for strapdown .* no attitude stream"):
        navigate_input(NavInput(streams, {}), FilterConfig(), "auto")
