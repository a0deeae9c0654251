"""`visnav import`: ArduPilot logs into dive folders, checked against the logs' own records."""
import json
import struct

import numpy as np
import pytest

from stereo_rig.dive.attitude import read_attitude_csv
from stereo_rig.dive.depth import read_depth_csv
from stereo_rig.dive.dvl import read_dvl_jsonl
from stereo_rig.dive.imu import read_imu_csv
from stereo_rig.dive.info import Dive
from visnav.cli import main
from visnav.importers.dive_writer import LogImportError


def _records(path, types):
    from pymavlink import mavutil
    m = mavutil.mavlink_connection(str(path), zero_time_base=True) if str(path).endswith(".BIN") else \
        mavutil.mavlink_connection(str(path))
    out = []
    while (msg := m.recv_match(type=types)) is not None:
        out.append(msg)
    return out


@pytest.fixture(scope="module")
def pier(tmp_path_factory):
    from conftest import SHARED_DATA
    log = SHARED_DATA / "ardusub/pier59_dvl_dive/00000029_filtered.BIN"
    if not log.exists():
        pytest.skip(f"{log} is absent")
    out = tmp_path_factory.mktemp("pier") / "dive"
    assert main(["import", "dataflash", str(log), "--out", str(out)]) == 0
    return log, out


def test_dataflash_import_keeps_every_imu_sample_in_units(pier):
    log, out = pier
    imu_msgs = [m for m in _records(log, ["IMU"]) if m.I == 0]
    imu = read_imu_csv(out / "nav/imu.csv")
    assert len(imu) == len(imu_msgs)
    assert imu.accel_m_s2[0] == pytest.approx([imu_msgs[0].AccX, imu_msgs[0].AccY, imu_msgs[0].AccZ], abs=1e-6)
    assert np.median(imu.accel_m_s2[:, 2]) == pytest.approx(-9.8, abs=0.1)     # FRD specific force, level
    assert np.diff(imu.t_s) == pytest.approx(np.diff([m.TimeUS * 1e-6 for m in imu_msgs]), abs=2e-6)


def test_dataflash_depth_follows_the_external_pressure_sensor(pier):
    log, out = pier
    baro = [m for m in _records(log, ["BARO"]) if m.I == 1]
    depth = read_depth_csv(out / "nav/depth.csv")
    info = Dive(out).info
    expected = np.array([m.Press for m in baro]) / (info.water_density_kg_m3 * 9.80665)
    assert len(depth) == len(baro)
    assert np.abs((depth.depth_m - depth.depth_m[0]) - (expected - expected[0])).max() < 1e-3
    assert 11.0 < depth.depth_m.mean() < 15.0       # the dive's 12.4-13.8 m (surface pressure assumed)


def test_dataflash_dvl_reports_are_the_deltas_over_their_dt(pier):
    log, out = pier
    viso = _records(log, ["VISO"])
    dvl = read_dvl_jsonl(out / "nav/dvl.jsonl")
    assert len(dvl.velocity) == len(viso) and dvl.stats.skipped == 0
    k = 100
    assert dvl.velocity_m_s[k] == pytest.approx(np.array([viso[k].PosDX, viso[k].PosDY, viso[k].PosDZ]) / viso[k].dt)
    line = json.loads((out / "nav/dvl.jsonl").read_text().splitlines()[k])
    assert line["derived"].startswith("VISO") and line["velocity_valid"] is True
    assert np.nanmax(dvl.altitude_m) == pytest.approx(2.32, abs=0.05)      # from RFND, the DVL's altitude


def test_dataflash_dive_says_where_its_times_come_from(pier):
    _, out = pier
    info = Dive(out).info
    manifest = json.loads((out / "manifest.json").read_text())
    assert info.start_time_source.startswith("file time")                  # no GPS fix in this log
    assert manifest["samples"]["attitude"] == len(read_attitude_csv(out / "nav/attitude.csv"))
    assert set(info.sensors) == {"imu", "depth", "attitude", "mag", "dvl"}
    assert (out / manifest["reference"]).exists()


def test_a_folder_holding_a_dive_is_refused(pier, capsys):
    log, out = pier
    assert main(["import", "dataflash", str(log), "--out", str(out)]) == 1
    assert "already holds a dive" in capsys.readouterr().err


def test_a_file_of_another_kind_is_refused_by_name(tmp_path, capsys):
    bad = tmp_path / "log.BIN"
    bad.write_bytes(b"PK\x03\x04 not a log")
    assert main(["import", "dataflash", str(bad), "--out", str(tmp_path / "d")]) == 1
    assert f"{bad}: not a DataFlash log" in capsys.readouterr().err
    assert main(["import", "tlog", str(bad), "--out", str(tmp_path / "d")]) == 1
    assert "not a MAVLink telemetry log" in capsys.readouterr().err


# --- tlog, written here with pymavlink ----------------------------------------------------------------------------

def _write_tlog(path, seconds=3.0, rate_hz=50.0, heartbeat=True, imu=True):
    """A tlog of an ArduSub vehicle at rest 10 m deep, yawing at 0.1 rad/s, with one corrupt frame."""
    from pymavlink.dialects.v20 import ardupilotmega as mav
    link = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    dvl_link = mav.MAVLink(None, srcSystem=1, srcComponent=197)
    t_unix, frames = 1.7e9, []
    for i in range(int(seconds * rate_hz)):
        boot = 100.0 + i / rate_hz
        recv = t_unix + i / rate_hz + 0.02 * (i % 3)                 # network delay 0-40 ms
        msgs = [link.heartbeat_encode(12, 3, 0, 0, 0)] if heartbeat and i % 50 == 0 else []
        if imu:
            msgs.append(link.raw_imu_encode(int(boot * 1e6), 0, 0, -1000, 100, 200, 0, 200, 0, 400))
        msgs.append(link.scaled_pressure2_encode(int(boot * 1e3), 1013.25 + 10 * 1025 * 9.80665 / 100, 0, 1500))
        msgs.append(link.attitude_encode(int(boot * 1e3), 0.0, 0.0, 0.1 * i / rate_hz, 0, 0, 0.1))
        if i % 5 == 0:
            msgs.append(dvl_link.vision_position_delta_encode(int(boot * 1e6), 100000, [0, 0, 0], [0.02, 0.0, 0.0],
                                                              99.0))
        for m in msgs:
            frames.append(struct.pack(">Q", int(recv * 1e6)) + m.pack(link if m.get_srcComponent() == 1 else dvl_link))
    frames.insert(10, struct.pack(">Q", int(t_unix * 1e6)) + b"\xfd\x09\x00\x00\x00\x01\x01\x00\x00\x00garbage!!")
    path.write_bytes(b"".join(frames))
    return t_unix


def test_tlog_import_converts_units_and_maps_boot_time_to_unix_time(tmp_path):
    log = tmp_path / "run.tlog"
    t_unix = _write_tlog(log)
    out = tmp_path / "dive"
    assert main(["import", "tlog", str(log), "--out", str(out), "--water-density", "1025"]) == 0
    imu = read_imu_csv(out / "nav/imu.csv")
    assert len(imu) == 150
    assert imu.accel_m_s2[0] == pytest.approx([0, 0, -9.80665])                  # mG -> m/s^2
    assert imu.gyro_rad_s[0] == pytest.approx([0.1, 0.2, 0.0])                   # mrad/s -> rad/s
    assert imu.t_s[0] == pytest.approx(t_unix, abs=1e-3)    # the least delayed message sets the offset
    assert np.diff(imu.t_s) == pytest.approx(0.02, abs=1e-6)                    # boot-time spacing, no jitter
    depth = read_depth_csv(out / "nav/depth.csv")
    assert depth.depth_m == pytest.approx(10.0, abs=0.01)
    att = read_attitude_csv(out / "nav/attitude.csv")
    assert np.radians(att.rpy_deg[-1, 2]) == pytest.approx(0.1 * 149 / 50, abs=1e-4)
    dvl = read_dvl_jsonl(out / "nav/dvl.jsonl")
    assert len(dvl.velocity) == 30 and dvl.velocity_m_s[0] == pytest.approx([0.2, 0, 0])   # 2 cm over 0.1 s
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["skipped"].get("bad_data", 0) >= 1
    assert any("IMU at 50.0 Hz" in n for n in manifest["notes"]) is False


def test_tlog_with_a_slow_imu_says_so(tmp_path):
    log = tmp_path / "slow.tlog"
    _write_tlog(log, seconds=10, rate_hz=2.0)
    out = tmp_path / "dive"
    assert main(["import", "tlog", str(log), "--out", str(out)]) == 0
    notes = json.loads((out / "manifest.json").read_text())["notes"]
    assert any("IMU at 2.0 Hz, below the 20 Hz strapdown needs" in n for n in notes)


@pytest.mark.parametrize("kwargs, message", [({"heartbeat": False}, "no HEARTBEAT of an ArduPilot autopilot"),
                                             ({"imu": False}, "the autopilot sent no IMU message")])
def test_tlog_without_what_a_dive_needs_names_it(tmp_path, capsys, kwargs, message):
    log = tmp_path / "bad.tlog"
    _write_tlog(log, **kwargs)
    with pytest.raises(LogImportError, match=message):
        from visnav.importers.tlog import read_tlog
        read_tlog(log, 1025.0)


def test_shared_tlog_skips_bad_frames_and_keeps_the_imu(shared_data, tmp_path):
    log = shared_data / "ardusub/surface_small/small.tlog"
    out = tmp_path / "dive"
    assert main(["import", "tlog", str(log), "--out", str(out)]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    n_raw = len(_records(log, ["RAW_IMU"]))
    assert manifest["samples"]["imu"] >= 0.9 * n_raw
    assert manifest["skipped"]["bad_data"] == 4
    assert manifest["samples"]["gps"] > 100 and Dive(out).info.sensors.keys() >= {"gps", "depth", "attitude"}
    assert any("below the 20 Hz" in n for n in manifest["notes"])          # RAW_IMU at 2 Hz


def test_an_interrupted_import_is_refused_by_readers_and_written_again(tmp_path, monkeypatch):
    from stereo_rig.dive.manifest import IncompleteDiveError
    from visnav.importers import dive_writer
    log = tmp_path / "run.tlog"
    _write_tlog(log)
    out = tmp_path / "dive"

    def killed(*args):
        raise KeyboardInterrupt
    monkeypatch.setattr(dive_writer.dvl, "write_dvl_jsonl", killed)
    assert main(["import", "tlog", str(log), "--out", str(out)]) == 130          # "interrupted"
    with pytest.raises(IncompleteDiveError, match="visnav import tlog"):
        Dive(out)
    monkeypatch.undo()
    assert main(["import", "tlog", str(log), "--out", str(out)]) == 0
    assert len(read_dvl_jsonl(out / "nav/dvl.jsonl").velocity) == 30 and not (out / ".partial").exists()


def test_an_install_without_the_log_libraries_says_which_extra(tmp_path, capsys, monkeypatch):
    import builtins
    real_import = builtins.__import__

    def no_pymavlink(name, *args, **kwargs):
        if name.startswith("pymavlink"):
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return real_import(name, *args, **kwargs)
    log = tmp_path / "run.tlog"
    _write_tlog(log)
    monkeypatch.setattr(builtins, "__import__", no_pymavlink)
    assert main(["import", "tlog", str(log), "--out", str(tmp_path / "d")]) == 1
    assert "visnav import tlog needs pymavlink: pip install 'underwater-visnav[logs]'" in capsys.readouterr().err


def test_a_damaged_log_is_a_one_line_error_naming_it(shared_data, tmp_path):
    """Found by fuzzing: pymavlink raised IndexError (byte 9, the FMT record's length, zeroed) or a bare
    Exception (an unknown format character) on a damaged DataFlash log."""
    from visnav.importers.dataflash import read_dataflash
    raw = (shared_data / "ardusub/surface_small/small.BIN").read_bytes()[:60_000]
    path = tmp_path / "damaged.BIN"
    for byte in (0x00, 0xFF):
        path.write_bytes(raw[:9] + bytes([byte]) + raw[10:])
        with pytest.raises(LogImportError, match="damaged.BIN: not a readable DataFlash log"):
            read_dataflash(path, 1025.0)


def test_dataflash_records_missing_their_fields_are_skipped_and_counted(shared_data, tmp_path):
    """Found by fuzzing: a damaged FMT record gave PARM records without their Value: AttributeError escaped."""
    from visnav.importers.dataflash import read_dataflash
    raw = (shared_data / "ardusub/surface_small/small.BIN").read_bytes()
    at = raw.index(b"PARMQNf")                       # the PARM format's field types: TimeUS, Name, Value
    fmt_end = raw.index(b"Value", at)
    path = tmp_path / "damaged.BIN"
    path.write_bytes(raw[:fmt_end] + b"Vxlue" + raw[fmt_end + 5:])
    s = read_dataflash(path, 1025.0)
    assert s.skipped["damaged_record"] > 0 and len(s.imu)
    assert any("damaged FMT record" in n for n in s.notes)
