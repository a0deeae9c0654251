"""Fuzzing every parser of outside data (tests/fuzzing.py has the harness, the contract and the profiles).

Seeds are the real files of ../shared/data where a parser reads such files (windows of their lines, then
mutated: bit flips, random bytes, truncation, insertion, stretches repeated or cut, lines duplicated, deleted,
swapped or replaced), plus generated structures where the data has none (NMEA, frames.csv, TOML edits).
Each test checks the contract on every input; the `*_keeps_good_records` tests damage one line and check that
every other record is still read.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from fuzzing import (TALLY, examples, keeps_good_records, mutated, one_damaged_line, run_file_parser, run_parser,
                     seed_lines, shared, window)
from stereo_rig.dive import attitude, depth, dvl, gps, imu, mag
from stereo_rig.dive.pairs import read_frames
from visnav.devices import dvl_a50

A50_JSON = ("dvl/a50_tcp_json/circle_2021-05-28.jsonl", "dvl/a50_tcp_json/still_60s.jsonl",
            "dvl/a50_tcp_json/no_bottom_lock.jsonl")
A50_SERIAL = "dvl/a50_serial/vendor_doc_examples.txt"
POOL = "nav/sonia_pool_2016-03-05_square"


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz")


@pytest.fixture(scope="module", autouse=True)
def report():
    """With FUZZ_REPORT set (`make fuzz`), the tally of this module's run is written there."""
    yield
    import os
    if os.environ.get("FUZZ_REPORT"):
        TALLY.write(os.environ["FUZZ_REPORT"])


def _line_keys(path, records) -> set:
    """Records identified by the bytes of the line they came from."""
    lines = path.read_bytes().splitlines()
    return {(lines[r.line - 1], type(r).__name__, getattr(getattr(r, "beam", None), "id", None)) for r in records}


# ------------------------------------------------------------------------------------------------- DVL A50

def _dvl_json_keys(path) -> set:
    log = dvl.read_dvl_jsonl(path)
    return _line_keys(path, log.velocity + log.dead_reckoning)


def _with_host_times(lines: list[bytes]) -> list[bytes]:
    """Raw A50 lines as a dive's nav/dvl.jsonl writes them: each object with the receive time host_time_s."""
    out, t = [], 1.6222e9
    for line in lines:
        obj = json.loads(line)
        t += obj.get("time", 100.0) * 1e-3
        out.append(json.dumps({**obj, "host_time_s": round(t, 6)}).encode() + b"\n")
    return out


@st.composite
def a50_json_seed(draw) -> list[bytes]:
    lines = draw(window(seed_lines(draw(st.sampled_from(A50_JSON))), 12))
    return _with_host_times(lines) if draw(st.booleans()) else lines


@examples(60)
@given(data=st.data())
def test_dvl_json(work, data):
    seed = b"".join(data.draw(a50_json_seed()))
    log = run_file_parser("dvl json", dvl.read_dvl_jsonl, work / "dvl.jsonl", data.draw(mutated(seed)))
    if isinstance(log, dvl.DvlLog):
        t = log.t_s
        assert np.all(np.diff(t) > 0), "velocity reports out of time order"
        assert not np.any(np.isfinite(log.velocity_m_s[~log.valid])), "an invalid report with a velocity"


@examples(40)
@given(data=st.data())
def test_dvl_json_keeps_good_records(work, data):
    lines = data.draw(a50_json_seed())
    k, damaged = data.draw(one_damaged_line(lines))
    keeps_good_records("dvl json", _dvl_json_keys, work / "dvl-keep.jsonl", lines, k, damaged)


def _dvl_serial_keys(path) -> set:
    log = dvl_a50.read_dvl_serial(path)
    return _line_keys(path, log.velocity + log.dead_reckoning + log.transducers)


@examples(40)
@given(data=st.data())
def test_dvl_serial(work, data):
    seed = b"".join(seed_lines(A50_SERIAL))
    run_file_parser("dvl serial", dvl_a50.read_dvl_serial, work / "dvl.txt", data.draw(mutated(seed)))


@examples(30)
@given(data=st.data())
def test_dvl_serial_keeps_good_records(work, data):
    lines = seed_lines(A50_SERIAL)
    k, damaged = data.draw(one_damaged_line(lines))
    keeps_good_records("dvl serial", _dvl_serial_keys, work / "dvl-keep.txt", lines, k, damaged)


# ------------------------------------------------------------------------------------------------- CSV streams

def _pool_csv_lines(kind: str) -> list[bytes]:
    """The real pool run's streams as the dive's CSV files (imu, depth, mag), or its IMU's attitude angles
    (integrated rates: real-looking degrees) as attitude.csv."""
    return _POOL_CSV.setdefault(kind, _make_pool_csv(kind))


_POOL_CSV: dict = {}


def _make_pool_csv(kind: str) -> list[bytes]:
    import tempfile
    from pathlib import Path

    from visnav.devices.pool_run import read_pool_run
    run = read_pool_run(shared(POOL))
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"{kind}.csv"
        if kind == "imu":
            imu.write_imu_csv(path, run.imu.t_s, run.imu.accel_m_s2, run.imu.gyro_rad_s)
        elif kind == "depth":
            depth.write_depth_csv(path, run.depth.t_s, run.depth.pressure_pa, "pressure_pa")
        elif kind == "mag":
            mag.write_mag_csv(path, run.mag.t_s, run.mag.field)
        else:
            dt = np.diff(run.imu.t_s, prepend=run.imu.t_s[0])
            rpy = (np.degrees(np.cumsum(run.imu.gyro_rad_s * dt[:, None], axis=0)) + 180.0) % 360.0 - 180.0
            attitude.write_attitude_csv(path, run.imu.t_s, rpy * [1.0, 0.5, 1.0])
        return path.read_bytes().splitlines(keepends=True)


CSV_READERS = {"imu": imu.read_imu_csv, "depth": depth.read_depth_csv, "mag": mag.read_mag_csv,
               "attitude": attitude.read_attitude_csv}


def _csv_keys(kind):
    def keys(path):
        samples = CSV_READERS[kind](path)
        values = [v for v in vars(samples).values() if isinstance(v, np.ndarray) and v is not samples.t_s]
        return {tuple(np.hstack([[t]] + [np.ravel(v[i]) for v in values])) for i, t in enumerate(samples.t_s)}
    return keys


@examples(30)
@pytest.mark.parametrize("kind", sorted(CSV_READERS))
@given(data=st.data())
def test_csv_stream(work, kind, data):
    seed = b"".join(data.draw(window(_pool_csv_lines(kind), 15, header=1)))
    samples = run_file_parser(f"{kind} csv", CSV_READERS[kind], work / f"{kind}.csv", data.draw(mutated(seed)))
    if not isinstance(samples, Exception):
        assert np.all(np.diff(samples.t_s) > 0)
        assert all(np.all(np.isfinite(v)) for v in vars(samples).values() if isinstance(v, np.ndarray))


@examples(20)
@pytest.mark.parametrize("kind", sorted(CSV_READERS))
@given(data=st.data())
def test_csv_stream_keeps_good_records(work, kind, data):
    lines = data.draw(window(_pool_csv_lines(kind), 12, header=1))
    k, damaged = data.draw(one_damaged_line(lines, header=1))
    keeps_good_records(f"{kind} csv", _csv_keys(kind), work / f"{kind}-keep.csv", lines, k, damaged)


# ------------------------------------------------------------------------------------------------- NMEA

@st.composite
def gps_lines(draw, n: int = 10) -> list[bytes]:
    """A dive's nav/gps.nmea: GGA and RMC fixes of a vehicle drifting at the surface (no real one in the data)."""
    t0 = draw(st.floats(1.5e9, 1.8e9))
    lat, lon = draw(st.floats(-80, 80)), draw(st.floats(-179, 179))
    out = []
    for k in range(n):
        t = t0 + k * draw(st.sampled_from([0.2, 1.0]))
        quality = draw(st.sampled_from([0, 1, 2, 4, 6]))
        sentence = gps.gga_sentence(t, lat + 1e-5 * k, lon - 1e-5 * k, 0.5, quality, 9, 0.8)
        if draw(st.integers(0, 3)) == 0:
            sentence = _rmc(t, lat + 1e-5 * k, lon - 1e-5 * k, quality > 0)
        out.append(f"{t:.6f},{sentence}\n".encode())
    return out


def _rmc(t: float, lat: float, lon: float, valid: bool) -> str:
    import time
    g = time.gmtime(t)
    body = (f"GPRMC,{g.tm_hour:02d}{g.tm_min:02d}{t % 60:05.2f},{'A' if valid else 'V'},"
            f"{gps.format_angle(lat, 2, 'NS', 5)},{gps.format_angle(lon, 3, 'EW', 5)},0.1,45.0,"
            f"{g.tm_mday:02d}{g.tm_mon:02d}{g.tm_year % 100:02d},,,A")
    return f"${body}*{gps.nmea_checksum(body):02X}"


def _gps_keys(path) -> set:
    return _line_keys(path, gps.read_gps_nmea(path).fixes)


@examples(40)
@given(data=st.data())
def test_gps_nmea(work, data):
    seed = b"".join(data.draw(gps_lines()))
    run_file_parser("gps nmea", gps.read_gps_nmea, work / "gps.nmea", data.draw(mutated(seed)))


@examples(30)
@given(data=st.data())
def test_gps_nmea_keeps_good_records(work, data):
    lines = data.draw(gps_lines())
    k, damaged = data.draw(one_damaged_line(lines))
    keeps_good_records("gps nmea", _gps_keys, work / "gps-keep.nmea", lines, k, damaged)


def _plain_nmea(lines: list[bytes]) -> list[bytes]:
    """A receiver's own log: the sentences without the dive's t_s prefix, a GSV among them."""
    gsv = "GPGSV,1,1,01,05,40,083,46"
    return [line.split(b",", 1)[1] for line in lines] + [f"${gsv}*{gps.nmea_checksum(gsv):02X}\n".encode()]


def _import_nmea(path):
    from datetime import date

    from visnav.importers.nmea import read_nmea
    return read_nmea(path, 1025.0, date(2024, 5, 1))


def _import_nmea_keys(path) -> set:
    return {sentence.encode() for _, sentence in _import_nmea(path).gps}


@examples(40)
@given(data=st.data())
def test_import_nmea(work, data):
    seed = b"".join(_plain_nmea(data.draw(gps_lines())))
    run_file_parser("import nmea", _import_nmea, work / "receiver.nmea", data.draw(mutated(seed)))


@examples(30)
@given(data=st.data())
def test_import_nmea_keeps_good_records(work, data):
    lines = _plain_nmea(data.draw(gps_lines()))
    k, damaged = data.draw(one_damaged_line(lines))
    keeps_good_records("import nmea", _import_nmea_keys, work / "receiver-keep.nmea", lines, k, damaged)


# ------------------------------------------------------------------------------------------------- frames.csv

@st.composite
def frames_lines(draw, n: int = 10) -> list[bytes]:
    t0 = draw(st.floats(1.5e9, 1.8e9))
    rows = [f"{k},{t0 + 0.2 * k:.6f},{t0 + 0.2 * k + 1e-4:.6f},0.004000\n".encode() for k in range(n)]
    return [b"index,t_left_s,t_right_s,exposure_s\n"] + rows


def _index(line: bytes):
    try:
        return int(line.split(b",")[0])
    except ValueError:
        return None


def _frames(path):
    return read_frames(path.parent)


def _frames_keys(path) -> set:
    return set(_frames(path))


@examples(40)
@given(data=st.data())
def test_frames_csv(work, data):
    (work / "stereo").mkdir(exist_ok=True)
    seed = b"".join(data.draw(frames_lines()))
    run_file_parser("frames.csv", _frames, work / "stereo" / "frames.csv", data.draw(mutated(seed)))


@examples(30)
@given(data=st.data())
def test_frames_csv_keeps_good_records(work, data):
    (work / "stereo-keep").mkdir(exist_ok=True)
    lines = data.draw(frames_lines())
    k, damaged = data.draw(one_damaged_line(lines, header=1))
    # a damaged index equal to another line's is a repeated pair: the first is kept (read_frames), which may be
    # the damaged one; nothing in the file tells them apart
    assume(_index(damaged[k]) not in {_index(line) for line in lines[1:]})
    keeps_good_records("frames.csv", _frames_keys, work / "stereo-keep" / "frames.csv", lines, k, damaged)
