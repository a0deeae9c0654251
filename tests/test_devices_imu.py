"""IMU, depth and magnetometer readers, and the SONIA pool run in MATLAB format."""
import numpy as np
import pytest

from stereo_rig.dive.depth import pressure_to_depth_m, read_depth_csv
from stereo_rig.dive.imu import imu_stream, read_imu_csv
from stereo_rig.dive.mag import read_mag_csv
from stereo_rig.dive.stream_stats import DeviceDataError
from visnav.devices.pool_run import read_pool_run

HEADER = "t_s,ax,ay,az,gx,gy,gz\n"


def _row(t, gz=0.01, az=-9.81):
    return f"{t:.3f},0.1,0.0,{az},0.0,0.0,{gz}\n"


def test_imu_csv_bad_rows_counted_with_positions(tmp_path):
    rows = [HEADER, _row(0.00), _row(0.01), "0.02,0.1,0.0\n", _row(0.03), _row(0.03), "0.04,0.1,nan,-9.8,0,0,0\n",
            _row(0.05, gz=45.0), _row(0.02), _row(0.06, az=-9810.0), "0.07,x,0,0,0,0,0\n", _row(0.08)]
    path = tmp_path / "imu.csv"
    path.write_text("".join(rows))
    imu = read_imu_csv(path)
    np.testing.assert_allclose(imu.t_s, [0.0, 0.01, 0.03, 0.08])
    assert imu.accel_m_s2.shape == (4, 3) and imu.gyro_rad_s.shape == (4, 3)
    assert imu.stats.counts == {"bad_row": 1, "duplicate": 1, "nan_field": 1, "implausible_rate": 1,
                                "time_not_increasing": 1, "implausible_accel": 1, "bad_number": 1}
    offsets = np.cumsum([0] + [len(r) for r in rows])
    for skip in imu.stats.skips:
        assert skip.byte_offset == offsets[skip.line - 1]
    assert imu.stats.first("implausible_rate").line == 8
    assert "deg/s" in imu.stats.first("implausible_rate").detail


def test_imu_wrong_header_and_g_units(tmp_path):
    path = tmp_path / "imu.csv"
    path.write_text("time,ax,ay,az,gx,gy,gz\n" + _row(0.0))
    with pytest.raises(DeviceDataError, match="header"):
        read_imu_csv(path)
    path.write_text(HEADER + "".join(_row(0.01 * i, az=-1.0) for i in range(10)))
    assert any("g, not m/s^2" in n for n in read_imu_csv(path).stats.notes)


def test_imu_live_stream_has_no_header():
    stream = imu_stream(live=True)
    rows = stream.feed((_row(1.0) + _row(1.01) + _row(1.01)).encode())
    assert [t for t, _ in rows] == [1.0, 1.01] and stream.stats.counts == {"duplicate": 1}


def test_depth_pressure_conversion_and_units(tmp_path):
    path = tmp_path / "depth.csv"
    path.write_text("t_s,pressure_pa\n0,101325\n1,201325\n2,1013.25\n3,111325\n")
    depth = read_depth_csv(path, water_density_kg_m3=1000.0, gravity_m_s2=10.0)
    np.testing.assert_allclose(depth.depth_m, [0.0, 10.0, 1.0])
    np.testing.assert_allclose(depth.pressure_pa, [101325, 201325, 111325])
    assert depth.stats.counts == {"implausible_pressure": 1} and depth.stats.skips[0].line == 4
    path.write_text("t_s,depth_m\n0,1.5\n1,201325.0\n2,2.5\n")
    depth = read_depth_csv(path)
    np.testing.assert_allclose(depth.depth_m, [1.5, 2.5])
    assert depth.pressure_pa is None and depth.stats.counts == {"implausible_depth": 1}
    assert pressure_to_depth_m(101325 + 1025 * 9.80665) == pytest.approx(1.0)


def test_mag_csv(tmp_path):
    path = tmp_path / "mag.csv"
    path.write_text("t_s,mx,my,mz\n0,0.2,0,0.4\n1,0.2,0.1\n2,0.1,0.1,0.4\n")
    mag = read_mag_csv(path)
    np.testing.assert_allclose(mag.field, [[0.2, 0, 0.4], [0.1, 0.1, 0.4]])
    assert mag.stats.counts == {"bad_row": 1}


def test_pool_run_arrays_units_and_frames(shared_data):
    run = read_pool_run(shared_data / "nav" / "sonia_pool_2016-03-05_square")
    assert len(run.imu) == 6678 and len(run.mag) == 6678 and len(run.depth) == 929 and len(run.dvl.velocity) == 246
    # body FRD: at rest-ish the specific force points up, az about -g; its norm about g
    f = run.imu.accel_m_s2
    assert np.median(f[:, 2]) < -8.5
    assert abs(np.median(np.linalg.norm(f, axis=1)) - 9.8) < 0.3
    assert np.abs(run.imu.gyro_rad_s).max() < 2.0                          # rad/s, not deg/s
    assert np.all(np.diff(run.imu.t_s) > 0) and 1.45e9 < run.imu.t_s[0] < 1.46e9
    # DVL: NaN columns kept as invalid reports, never zero; speeds of a pool run
    assert run.dvl.valid.sum() == 237 and run.dvl.stats.counts == {"nan_field": 9}
    assert np.isnan(run.dvl.velocity_m_s[~run.dvl.valid]).all()
    assert np.nanmax(np.linalg.norm(run.dvl.velocity_m_s, axis=1)) < 1.0
    # depth from absolute pressure, fresh water: a pool a few decimetres deep
    assert 0.0 < run.depth.depth_m.min() < run.depth.depth_m.max() < 1.0
    assert run.mounts["dvl"] == ((0.0, 0.0, 0.15), (0.0, 0.0, 45.0))
    t0 = max(run.imu.t_s[0], run.dvl.t_s[0], run.depth.t_s[0])
    assert t0 - run.imu.t_s[0] < 1.0                                       # the streams share one clock
