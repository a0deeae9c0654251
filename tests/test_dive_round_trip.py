"""Every file kind of stereo_rig.dive: written by its writer, read back by its reader with the same values; a
corrupt line is skipped and counted at its line (navigation files) or named with its line number (tables of
records). dive.toml and the stereo pairs: tests/test_dive_files.py."""
import numpy as np
import pytest

from stereo_rig.dive.depth import read_depth_csv, write_depth_csv
from stereo_rig.dive.dvl import Beam, read_dvl_jsonl, velocity_message, write_dvl_jsonl
from stereo_rig.dive.events import EventsError, read_events, write_events
from stereo_rig.dive.gps import gga_sentence, read_gps_nmea, write_gps_nmea
from stereo_rig.dive.imu import read_imu_csv, write_imu_csv
from stereo_rig.dive.mag import read_mag_csv, write_mag_csv
from stereo_rig.dive.velocities import VelocityFileError, VelocityRow, read_velocities_csv, write_velocities

T0 = 1767225600.0


def _insert_line(path, number: int, text: str) -> None:
    """Put `text` as line `number` (1-based) of the file."""
    lines = path.read_text().splitlines(keepends=True)
    lines.insert(number - 1, text + "\n")
    path.write_text("".join(lines))


def _no_temporary_files(folder) -> bool:
    return not list(folder.glob(".*tmp*"))


def test_imu_csv_round_trip_and_a_corrupt_row_counted(tmp_path):
    rng = np.random.default_rng(1)
    t = T0 + np.arange(5) * 0.01
    accel, gyro = rng.normal(0, 1, (5, 3)) + [0, 0, -9.81], rng.normal(0, 0.1, (5, 3))
    path = tmp_path / "nav" / "imu.csv"
    write_imu_csv(path, t, accel, gyro)
    back = read_imu_csv(path)
    assert np.allclose(back.t_s, t, atol=1e-6, rtol=0)
    assert np.allclose(back.accel_m_s2, accel, atol=1e-7) and np.allclose(back.gyro_rad_s, gyro, atol=1e-7)
    assert back.stats.skipped == 0 and _no_temporary_files(path.parent)
    _insert_line(path, 3, f"{T0 + 0.015:.6f},0.1,0.2")                     # a row cut short
    back = read_imu_csv(path)
    assert len(back) == 5 and back.stats.counts["bad_row"] == 1 and back.stats.first("bad_row").line == 3


@pytest.mark.parametrize("column, values", [("depth_m", [1.0, 1.5, 2.25]),
                                            ("pressure_pa", [111000.0, 112000.5, 113000.0])])
def test_depth_csv_round_trip_either_column(tmp_path, column, values):
    path = tmp_path / "depth.csv"
    write_depth_csv(path, T0 + np.arange(3.0), np.array(values), column)
    assert path.read_text().splitlines()[0] == f"t_s,{column}"
    back = read_depth_csv(path)
    if column == "depth_m":
        assert np.allclose(back.depth_m, values) and back.pressure_pa is None
    else:
        assert np.allclose(back.pressure_pa, values)
        assert back.depth_m[0] == pytest.approx((111000.0 - 101325.0) / (1025.0 * 9.80665))
    _insert_line(path, 2, "not,a number")
    assert read_depth_csv(path).stats.first("bad_number").line == 2


def test_depth_writer_refuses_an_unknown_column(tmp_path):
    with pytest.raises(ValueError, match="'depth_ft'"):
        write_depth_csv(tmp_path / "depth.csv", np.array([T0]), np.array([1.0]), "depth_ft")
    assert not (tmp_path / "depth.csv").exists()


def test_mag_csv_round_trip_and_a_nan_row_counted(tmp_path):
    field = np.array([[0.2, 0.0, 0.4], [0.21, 0.01, 0.39], [0.2, -0.02, 0.41]])
    path = tmp_path / "mag.csv"
    write_mag_csv(path, T0 + np.arange(3.0), field)
    back = read_mag_csv(path)
    assert np.allclose(back.field, field) and np.allclose(back.t_s, T0 + np.arange(3.0))
    _insert_line(path, 4, f"{T0 + 1.5:.6f},nan,0,0")
    back = read_mag_csv(path)
    assert len(back) == 3 and back.stats.first("nan_field").line == 4


def test_dvl_jsonl_round_trip_and_a_truncated_line_counted(tmp_path):
    beams = tuple(Beam(i, 0.1 * i, 2.0 + i, -40.0, -88.0, True) for i in range(4))
    messages = [velocity_message(T0 + 0.2 * k, [0.3, -0.1 * k, 0.02], k != 2, 2.0 + k, 0.002, np.eye(3) * 1e-6,
                                 beams, 0.2) for k in range(4)]
    for m in messages:
        m["host_time_s"] = m["time_of_validity"] * 1e-6 + 0.01
    path = tmp_path / "nav" / "dvl.jsonl"
    write_dvl_jsonl(path, messages)
    log = read_dvl_jsonl(path)
    assert np.allclose(log.t_s, T0 + 0.2 * np.arange(4), atol=1e-6, rtol=0)
    assert log.valid.tolist() == [True, True, False, True]
    assert np.allclose(log.velocity_m_s[1], [0.3, -0.1, 0.02]) and np.isnan(log.velocity_m_s[2]).all()
    assert log.altitude_m[3] == 5.0 and log.velocity[0].beams == beams
    assert np.allclose(log.velocity[0].covariance, np.eye(3) * 1e-6) and _no_temporary_files(path.parent)
    _insert_line(path, 2, '{"vx": 0.1, "vy"')
    log = read_dvl_jsonl(path)
    assert len(log.velocity) == 4 and log.stats.first("truncated_json").line == 2


def test_gps_nmea_round_trip_and_a_bad_checksum_counted(tmp_path):
    fixes = [(T0 + k, 43.69 + 1e-5 * k, 7.29 - 2e-5 * k) for k in range(3)]
    path = tmp_path / "gps.nmea"
    write_gps_nmea(path, [(t, gga_sentence(t, lat, lon, 0.0, 4, 12, 0.7)) for t, lat, lon in fixes])
    log = read_gps_nmea(path)
    assert [f.t_s for f in log.fixes] == pytest.approx([t for t, _, _ in fixes], abs=1e-6)
    assert [f.lat_deg for f in log.fixes] == pytest.approx([lat for _, lat, _ in fixes], abs=1e-8)
    assert [f.lon_deg for f in log.fixes] == pytest.approx([lon for _, _, lon in fixes], abs=1e-8)
    assert {f.quality for f in log.fixes} == {4} and log.fixes[0].satellites == 12
    sentence = gga_sentence(T0 + 1.5, 43.7, 7.3)
    _insert_line(path, 2, f"{T0 + 1.5:.6f},{sentence[:-2]}00")
    log = read_gps_nmea(path)
    assert len(log.fixes) == 3 and log.stats.first("bad_checksum").line == 2


def test_events_round_trip_in_time_order_and_a_bad_line_named(tmp_path):
    events = [(T0 + 9.5, "gps_fix", "antenna out of the water"), (T0 + 2.0, "dvl_lock_lost", "3 beams, 2.1 m")]
    path = tmp_path / "truth" / "events.csv"
    write_events(path, events)
    assert read_events(path) == [(pytest.approx(T0 + 2.0), "dvl_lock_lost", "3 beams, 2.1 m"),
                                 (pytest.approx(T0 + 9.5), "gps_fix", "antenna out of the water")]
    _insert_line(path, 3, "soon,gps_fix_lost,")
    with pytest.raises(EventsError, match=r"events.csv:3"):
        read_events(path)


def test_velocities_round_trip_and_a_bad_line_named(tmp_path):
    nan6 = np.full(6, np.nan)
    rows = [VelocityRow(T0 + 0.5, np.array([0.1, -0.4, 0.05, 0.0, 0.01, 0.0]), np.full(6, 1e-4), 80, True, 0.9,
                        "measured"),
            VelocityRow(T0 + 1.5, nan6, nan6, 0, False, 0.0, "constant_velocity", "lost"),
            VelocityRow(T0 + 2.5, np.array([0.2, 0.0, 0.0, np.nan, np.nan, 0.0]), np.full(6, 4e-4), 50, True, 0.7,
                        "measured")]
    path = tmp_path / "VEL.csv"
    write_velocities(path, rows)
    v = read_velocities_csv(path)
    assert np.allclose(v.t_s, [r.t_s for r in rows])
    assert v.valid.tolist() == [True, False, True] and v.inliers.tolist() == [80, 0, 50]
    assert np.allclose(v.velocity_m_s[[0, 2]], [[0.1, -0.4, 0.05], [0.2, 0.0, 0.0]])
    assert np.isnan(v.velocity_m_s[1]).all()
    assert np.allclose(v.covariance[2], np.eye(3) * 4e-4) and _no_temporary_files(tmp_path)
    _insert_line(path, 3, "x" + path.read_text().splitlines()[1])
    with pytest.raises(VelocityFileError, match=r"VEL.csv: line 3"):
        read_velocities_csv(path)
