"""The autopilot's MAVLink messages in the dive format's units: each IMU message's scaling, an absent IMU's zeros,
depth from pressure with the water density stated, the boot clock mapped onto the host's, GPS fix types, and
the real ArduSub telemetry log read through the same reader."""
import math

import numpy as np
import pytest

from visnav.devices.emulators import _mavlink
from visnav.devices.mavlink_in import AutopilotReader, BootClock, imu_values

m = _mavlink()
ENCODER = m.MAVLink(None, srcSystem=1, srcComponent=1)


def _from(msg, system=1, component=1):
    """A message as received: packed and parsed again, with its source ids."""
    enc = m.MAVLink(None, srcSystem=system, srcComponent=component)
    return enc.parse_char(msg.pack(enc))


def test_imu_messages_are_scaled_to_m_s2_and_rad_s():
    level = [0.0, 0.0, -9.80665, 0.0, 0.0, 0.1]
    scaled = m.MAVLink_scaled_imu2_message(1000, 0, 0, -1000, 0, 0, 100, 0, 0, 0, 0)
    raw = m.MAVLink_raw_imu_message(1_000_000, 0, 0, -1000, 0, 0, 100, 0, 0, 0, 0, 0)     # ArduPilot: mG, mrad/s
    high = m.MAVLink_highres_imu_message(1_000_000, 0.0, 0.0, -9.80665, 0.0, 0.0, 0.1, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    for msg in (scaled, raw, high):
        assert imu_values(_from(msg)) == pytest.approx(level, abs=1e-6)


def test_absent_imu_sending_zeros_is_skipped_and_the_real_one_used():
    reader = AutopilotReader("auto")
    zeros = _from(m.MAVLink_scaled_imu2_message(1000, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0))
    real = _from(m.MAVLink_raw_imu_message(1_000_000, 10, -20, -990, 1, 2, 3, 0, 0, 0, 0, 0))
    assert reader.read(zeros, 5000.0) == []
    (name, (t, values)), = reader.read(real, 5000.0)
    assert name == "imu" and reader.imu_type == "RAW_IMU"
    assert values[2] == pytest.approx(-0.990 * 9.80665) and values[5] == pytest.approx(0.003)
    assert reader._imu["SCALED_IMU2"].stats.counts["implausible_accel"] == 1


def test_depth_from_the_external_pressure_sensor_with_the_density_stated():
    depth_hpa = (101325.0 + 10.0 * 1025.0 * 9.80665) / 100.0        # 10 m of sea water
    sea, fresh = AutopilotReader(None), AutopilotReader(None, water_density_kg_m3=1000.0)
    board = _from(m.MAVLink_scaled_pressure_message(1000, 1013.25, 0.0, 2500, 0))
    external = _from(m.MAVLink_scaled_pressure2_message(1000, depth_hpa, 0.0, 1200, 0))
    assert sea.read(board, 10.0) == []                                   # SCALED_PRESSURE: the board's own
    (_, (_, d_sea)), = sea.read(external, 10.0)
    (_, (_, d_fresh)), = fresh.read(external, 10.0)
    assert d_sea == pytest.approx(10.0, abs=1e-3) and d_fresh == pytest.approx(10.25, abs=1e-3)
    wrong_unit = _from(m.MAVLink_scaled_pressure2_message(1100, 1.0, 0.0, 1200, 0))     # 100 Pa: not hPa
    assert sea.read(wrong_unit, 10.1) == [] and sea.depth.stats.counts["implausible_pressure"] == 1


def test_only_the_autopilot_component_is_read():
    reader = AutopilotReader("auto")
    imu = m.MAVLink_scaled_imu_message(1000, 0, 0, -1000, 0, 0, 0, 0, 0, 0, 0)
    assert reader.read(_from(imu, component=197), 1.0) == []       # another companion, or our own echo
    assert reader.read(_from(imu, system=2), 1.0) == []
    assert len(reader.read(_from(imu), 1.0)) == 1


def test_boot_clock_takes_the_least_delay_and_restarts_after_a_reboot():
    clock = BootClock()
    host = 1.767e9
    assert clock.host_time(10.0, host + 10.0 + 0.030) == pytest.approx(host + 10.030)
    assert clock.host_time(10.1, host + 10.1 + 0.002) == pytest.approx(host + 10.102)   # less delay: new offset
    assert clock.host_time(10.2, host + 10.2 + 0.050) == pytest.approx(host + 10.202, abs=2e-5)  # late: held
    assert clock.host_time(0.5, host + 20.0) == pytest.approx(host + 20.0)              # rebooted: measured again


def test_gps_fix_types_and_hdop():
    reader = AutopilotReader(None)
    fix = _from(m.MAVLink_gps_raw_int_message(1_000_000, 3, 483861418, -1246305732, 0, 160, 65535, 0, 0, 21))
    none = _from(m.MAVLink_gps_raw_int_message(1_100_000, 1, 0, 0, 0, 65535, 65535, 0, 0, 0))
    (_, f), = reader.read(fix, 100.0)
    (_, n), = reader.read(none, 100.1)
    assert f.valid and f.quality == 1 and f.hdop == pytest.approx(1.6)
    assert (f.lat_deg, f.lon_deg) == pytest.approx((48.3861418, -124.6305732))
    assert not n.valid and n.hdop == 1.0


def test_real_ardusub_telemetry_log_reads_in_dive_units(shared_data):
    """small.tlog: ArduSub 4.1 at the surface; RAW_IMU at 2 Hz, SCALED_IMU2 all zeros (no second IMU),
    SCALED_PRESSURE2 the Bar30 at the surface."""
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(shared_data / "ardusub/surface_small/small.tlog"))
    reader = AutopilotReader("auto")
    got = {"imu": [], "depth": [], "attitude": []}
    while (msg := log.recv_match()) is not None:
        for name, item in reader.read(msg, getattr(msg, "_timestamp", 0.0)):
            got.setdefault(name, []).append(item)
    assert reader.imu_type == "RAW_IMU" and len(got["imu"]) > 400
    f = np.array([v[:3] for _, v in got["imu"]])
    assert np.median(np.linalg.norm(f, axis=1)) == pytest.approx(9.81, abs=0.15) and np.median(f[:, 2]) < -9.5
    depth = np.array([d for _, d in got["depth"]])
    assert len(depth) > 500 and np.all(np.abs(depth) < 0.5)           # at the surface
    assert len(got["attitude"]) > 5000 and all(abs(a[3]) <= math.pi for a in got["attitude"])
