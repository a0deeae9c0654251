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


def test_one_row_with_a_time_far_ahead_costs_only_itself(tmp_path):
    """Found by fuzzing: one bit flipped in a timestamp's first digit (1 -> 3: 63 years ahead) made every later row
    "time_not_increasing"; a whole file is ordered with hindsight (stream_stats.increasing)."""
    rows = [HEADER, _row(1.0), _row(1.01), "3.020,0.1,0.0,-9.81,0.0,0.0,0.01\n", _row(1.03), _row(1.04), _row(1.04)]
    path = tmp_path / "imu.csv"
    path.write_text("".join(rows))
    imu = read_imu_csv(path)
    np.testing.assert_allclose(imu.t_s, [1.0, 1.01, 1.03, 1.04])
    assert imu.stats.counts == {"time_not_increasing": 1, "duplicate": 1}
    assert [s.line for s in imu.stats.skips] == [4, 7]


def test_increasing_keeps_the_longest_run():
    from stereo_rig.dive.stream_stats import increasing
    assert increasing([1, 2, 3, 9e9, 4, 5]) == [True, True, True, False, True, True]
    assert increasing([9e9, 1, 2]) == [False, True, True]
    assert increasing([1, 2, 3, 9e9, 4]) == [True, True, True, False, True]      # a tie: the least span kept
    assert increasing([1, -9e9, 3, 4]) == [True, False, True, True]
    assert increasing([100, 99, 103, 104]) == [True, False, True, True]          # a tie: the earliest kept
    assert increasing([1, 1, 2, float("nan"), 3]) == [True, False, True, False, True]
    assert increasing([1, 1, 2], strict=False) == [True, True, True]
    assert increasing([]) == []


def test_a_damaged_matlab_header_is_refused_not_read(tmp_path, shared_data):
    """Found by fuzzing: one flipped byte of the text header made scipy read the file as MATLAB 4 and allocate
    1.7 GB for a 3.5 kB file; scipy's MatReadError escaped on a truncated one."""
    from visnav.devices.pool_run import read_mat_matrix
    raw = (shared_data / "nav/sonia_pool_2016-03-05_square/DATA_DVL.mat").read_bytes()
    path = tmp_path / "DATA_DVL.mat"
    path.write_bytes(b"\x00" + raw[1:])
    with pytest.raises(DeviceDataError, match="not a MATLAB 5 file"):
        read_mat_matrix(path, 4)
    path.write_bytes(raw[:200])
    with pytest.raises(DeviceDataError, match="DATA_DVL.mat: not a readable MATLAB file"):
        read_mat_matrix(path, 4)
