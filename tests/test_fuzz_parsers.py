"""Fuzzing every parser of outside data (tests/fuzzing.py has the harness, the contract and the profiles).

Seeds are the real files of ../shared/data where a parser reads such files (windows of their lines, then
mutated: bit flips, random bytes, truncation, insertion, stretches repeated or cut, lines duplicated, deleted,
swapped or replaced), plus generated structures where the data has none (NMEA, frames.csv, TOML edits).
Each test checks the contract on every input; the `*_keeps_good_records` tests damage one line and check that
every other record is still read.
"""
from __future__ import annotations

import functools
import json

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


@functools.lru_cache(maxsize=1)
def _pool_run(folder):
    from visnav.devices.pool_run import read_pool_run
    return read_pool_run(folder)


def _make_pool_csv(kind: str) -> list[bytes]:
    import tempfile
    from pathlib import Path

    run = _pool_run(shared(POOL))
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


# ------------------------------------------------------------------------------------------------- Ping protocol, Ping Viewer logs

PING_LOG = "sonar/ping360_viewer_log/ping360_sector.bin"


def _real_frames() -> list[bytes]:
    """The Ping360 messages of the real Ping Viewer log, each a whole frame."""
    from visnav.sonar.viewer_log import read_viewer_log
    if not _FRAMES:
        _FRAMES.extend(r.frame.to_bytes() for r in read_viewer_log(shared(PING_LOG))[1])
    return _FRAMES


_FRAMES: list = []


def _parse_stream(data: bytes):
    from visnav.sonar import protocol
    frames, issues = protocol.parse_bytes(data)
    lines = []
    for frame in frames:
        try:
            lines.append(protocol.decode_device_data(frame))
        except protocol.ProtocolError:
            pass
    return frames, issues


@examples(40)
@given(data=st.data())
def test_ping_protocol(data):
    frames = _real_frames()
    start = data.draw(st.integers(0, len(frames) - 3))
    seed = b"".join(frames[start:start + 3])
    stream = data.draw(mutated(seed, lines=False))
    got = run_parser("ping protocol", _parse_stream, stream, size=len(stream))
    frames_out, issues = got
    assert sum(len(f.payload) + 10 for f in frames_out) + sum(i.size for i in issues) == len(stream)


@examples(30)
@given(data=st.data())
def test_ping_protocol_keeps_good_frames(data):
    """Damage inside one frame (bits flipped, bytes replaced, cut or inserted) loses no other frame."""
    frames = _real_frames()
    start = data.draw(st.integers(0, len(frames) - 4))
    seed = frames[start:start + 4]
    k = data.draw(st.integers(0, 3))
    damaged = seed[:k] + [data.draw(mutated(seed[k], lines=False))] + seed[k + 1:]
    stream = b"".join(damaged)
    frames_out, _ = run_parser("ping protocol", _parse_stream, stream, size=len(stream))
    got = {f.to_bytes() for f in frames_out}
    lost = [f for i, f in enumerate(seed) if i != k and f not in got]
    assert not lost, f"damaging frame {k} lost {len(lost)} other frames"


@examples(30)
@given(data=st.data(), chunks=st.lists(st.integers(1, 700), min_size=1, max_size=30))
def test_ping_stream_in_chunks(data, chunks):
    """Fed in pieces of any size, the streaming parser finds what it finds in the whole stream."""
    from visnav.sonar import protocol
    frames = _real_frames()
    stream = data.draw(mutated(b"".join(frames[:3]), lines=False))
    whole = protocol.parse_bytes(stream)[0]

    def chunked(raw):
        parser, out, i = protocol.StreamParser(), [], 0
        for n in chunks * (len(raw) // max(1, sum(chunks)) + 1):
            out += parser.feed(raw[i:i + n])
            i += n
        return out + parser.feed(raw[i:]) + parser.finish()
    assert run_parser("ping protocol", chunked, stream, size=len(stream)) == whole


def _viewer_log(path):
    from visnav.sonar.viewer_log import ScanLineReader
    reader = ScanLineReader(path)
    return list(reader), reader.issues


@examples(40)
@given(data=st.data())
def test_ping_viewer_log(work, data):
    raw = shared(PING_LOG).read_bytes()[:20000]       # the header and the first records
    run_file_parser("ping viewer log", _viewer_log, work / "log.bin", data.draw(mutated(raw, lines=False)))


@examples(25)
@given(data=st.data())
def test_ping_viewer_log_keeps_good_records(work, data):
    from test_sonar_log import independent_records
    raw = shared(PING_LOG).read_bytes()
    records = independent_records(raw)[:8]
    k = data.draw(st.integers(0, len(records) - 1))
    start, message_at, message, _ = records[k]
    end = message_at + len(message)
    damaged = raw[:message_at] + data.draw(mutated(message, lines=False)) + raw[end:records[-1][1] + len(records[-1][2])]
    lines, _ = run_file_parser("ping viewer log", _viewer_log, work / "log-keep.bin", damaged)
    got = {line.offset for line in lines}
    kept_before = {s for s, *_ in records[:k]}
    assert kept_before <= got, "records before the damaged one lost"
    assert len(got - kept_before) >= len(records) - k - 1, "records after the damaged one lost"


# ------------------------------------------------------------------------------------------------- MATLAB pool run

@examples(40)
@pytest.mark.parametrize("name,rows", [("DATA_DVL.mat", 4), ("DATA_BARO.mat", 2)])
@given(data=st.data())
def test_pool_run_mat(work, name, rows, data):
    from visnav.devices.pool_run import read_mat_matrix
    raw = (shared(POOL) / name).read_bytes()
    run_file_parser("pool run .mat", read_mat_matrix, work / name, data.draw(mutated(raw, lines=False)), rows)


@examples(5)
@given(data=st.data())
def test_pool_run_folder(work, data):
    """The whole pool-run reader with its DVL file damaged."""
    import shutil

    from visnav.devices.pool_run import read_pool_run
    folder = work / "pool"
    if not (folder / "DATA_IMU.mat").exists():
        shutil.copytree(shared(POOL), folder, dirs_exist_ok=True)
    raw = (shared(POOL) / "DATA_DVL.mat").read_bytes()
    run_file_parser("pool run .mat", lambda p: read_pool_run(p.parent), folder / "DATA_DVL.mat",
                    data.draw(mutated(raw, lines=False)))


# ------------------------------------------------------------------------------------------------- calibrations

KITTI = "vo/kitti_seq_a"
KITTI_SIZE = (1226, 370)


def _calibration_seeds(folder) -> dict:
    """Real calibrations written in every format load_calibration reads: name -> (file to damage, file to load,
    image size to pass)."""
    import shutil

    import yaml

    from calib_files import kalibr_doc, write_ros_pair, write_yaml
    from stereo_rig.calibration import load_calibration, write_calibration_yaml
    if _CALIBS:
        return _CALIBS
    kitti = load_calibration(shared(KITTI) / "calib.txt", KITTI_SIZE)
    for kind in ("kitti", "middlebury", "stereopi", "opencv-yaml", "opencv-xml", "opencv-json", "kalibr", "ros"):
        (folder / kind).mkdir(parents=True, exist_ok=True)
    shutil.copy(shared(KITTI) / "calib.txt", folder / "kitti" / "calib.txt")
    shutil.copy(shared("stereo/middlebury/motorcycle/scene.json"), folder / "middlebury" / "scene.json")
    shutil.copytree(shared("underwater/stereopi_berm1/calib_reference"), folder / "stereopi", dirs_exist_ok=True)
    for ext in ("yaml", "xml", "json"):
        write_calibration_yaml(kitti.rectify(), folder / f"opencv-{ext}" / f"calibration.{ext}")
    write_yaml(folder / "kalibr" / "camchain.yaml", kalibr_doc(kitti))
    write_ros_pair(kitti.rectify(), folder / "ros")
    _CALIBS.update({
        "kitti": ("calib.txt", "calib.txt"), "middlebury": ("scene.json", "scene.json"),
        "stereopi": ("rot_mat.npy", "cam_mats_left.npy"), "opencv-yaml": ("calibration.yaml",) * 2,
        "opencv-xml": ("calibration.xml",) * 2, "opencv-json": ("calibration.json",) * 2,
        "kalibr": ("camchain.yaml",) * 2, "ros": ("right.yaml", "left.yaml")})
    _CALIBS["_docs"] = {"kalibr": kalibr_doc(kitti), "ros": yaml.safe_load((folder / "ros" / "right.yaml").read_text())}
    return _CALIBS


_CALIBS: dict = {}


def _load_calibration(path, load: str, size):
    from stereo_rig.calibration import load_calibration
    return load_calibration(path.parent / load, size)


@examples(20)
@pytest.mark.parametrize("kind", ["kitti", "middlebury", "stereopi", "opencv-yaml", "opencv-xml", "opencv-json",
                                  "kalibr", "ros"])
@given(data=st.data())
def test_calibration(tmp_path_factory, kind, data):
    folder = tmp_path_factory.getbasetemp() / "calibrations"
    seeds = _calibration_seeds(folder)
    damage, load = seeds[kind]
    path = folder / kind / damage
    raw = path.read_bytes()
    size = data.draw(st.sampled_from([None, KITTI_SIZE]))
    try:
        run_file_parser("calibration", _load_calibration, path, data.draw(mutated(raw, lines=kind != "stereopi")),
                        load, size)
    finally:
        path.write_bytes(raw)


@examples(40)
@pytest.mark.parametrize("kind", ["kalibr", "ros"])
@given(data=st.data())
def test_calibration_yaml_structure(tmp_path_factory, kind, data):
    """Kalibr and camera_info documents with values of any type where numbers, lists and tables belong."""
    import yaml

    from fuzzing import edited_doc
    folder = tmp_path_factory.getbasetemp() / "calibrations"
    seeds = _calibration_seeds(folder)
    damage, load = seeds[kind]
    path = folder / kind / damage
    raw = path.read_bytes()
    doc = data.draw(edited_doc(seeds["_docs"][kind]))
    try:
        run_file_parser("calibration", _load_calibration, path, yaml.safe_dump(doc).encode(), load, KITTI_SIZE)
    finally:
        path.write_bytes(raw)


# ------------------------------------------------------------------------------------------------- TOML: dive.toml, scenarios, configs

def _config_loaders() -> dict:
    """Every reader of a TOML file of the project: name -> (loader of a path, its real seed file or None)."""
    from pathlib import Path

    from recon.dense import load_stereo_config
    from stereo_rig.core.config_files import configs_dir
    from stereo_rig.dive.info import read_dive_info
    from visnav.commands.capture import load_capture_config
    from visnav.mapping.config import load_map_config
    from visnav.nav.filter_config import load_filter_config
    from visnav.pipeline.settings import load_process_settings
    from visnav.sim.scenario import load_scenario
    from visnav.sonar.map_dive import load_mapping_config
    root = Path(configs_dir())
    return {"dive.toml": (lambda p: read_dive_info(p.parent), None),
            "scenario": (load_scenario, root / "scenarios" / "demo.toml"),
            "scenario tank": (load_scenario, root / "scenarios" / "tank.toml"),
            "nav.toml": (load_filter_config, root / "nav.toml"), "stereo.toml": (load_stereo_config, root / "stereo.toml"),
            "map.toml": (load_map_config, root / "map.toml"), "sonar.toml": (load_mapping_config, root / "sonar.toml"),
            "process.toml": (load_process_settings, root / "process.toml"),
            "capture.toml": (load_capture_config, root / "capture.toml")}


DIVE_TOML = b'''format = "dive/1"
name = "pier59"
start_time_s = 1767812400.5
start_time_source = "gps"
sound_speed_m_s = 1490.0
water_density_kg_m3 = 1025.0

[origin]
lat_deg = 47.6062
lon_deg = -122.3421

[sensors.imu]
position_m = [0.0, 0.0, 0.0]
rotation_rpy_deg = [0.0, 0.0, 0.0]

[sensors.dvl]
position_m = [-0.1, 0.0, 0.15]
rotation_rpy_deg = [0.0, 0.0, 45.0]

[sensors.sonar]
position_m = [0.2, 0.0, -0.1]
rotation_rpy_deg = [0.0, 0.0, 0.0]
log_start_time_s = 1767812401.0
'''


def _toml_seed(name: str) -> bytes:
    loader, seed = _config_loaders()[name]
    return DIVE_TOML if seed is None else seed.read_bytes()


CONFIGS = ["dive.toml", "scenario", "scenario tank", "nav.toml", "stereo.toml", "map.toml", "sonar.toml",
           "process.toml", "capture.toml"]


@examples(15)
@pytest.mark.parametrize("name", CONFIGS)
@given(data=st.data())
def test_toml_bytes(work, name, data):
    (work / name).mkdir(exist_ok=True)
    run_file_parser(name, _config_loaders()[name][0], work / name / "dive.toml",
                    data.draw(mutated(_toml_seed(name))))


@examples(25)
@pytest.mark.parametrize("name", CONFIGS)
@given(data=st.data())
def test_toml_structure(work, name, data):
    """The real documents with values of any type (numbers, strings, lists, tables) put where others belong,
    keys removed and unknown keys added."""
    import tomllib

    from fuzzing import edited_doc, toml_text
    (work / name).mkdir(exist_ok=True)
    doc = data.draw(edited_doc(tomllib.loads(_toml_seed(name).decode())))
    run_file_parser(name, _config_loaders()[name][0], work / name / "dive.toml", toml_text(doc).encode())


# ------------------------------------------------------------------------------------------------- trajectories

def _tum_lines() -> list[bytes]:
    from scipy.spatial.transform import Rotation

    from stereo_rig.core.trajectory import read_kitti_poses
    poses = read_kitti_poses(shared(KITTI) / "poses.txt")
    q = Rotation.from_matrix(poses[:, :3, :3]).as_quat()
    return [f"{1.6e9 + 0.1 * k:.6f} {x:.6f} {y:.6f} {z:.6f} {a:.9f} {b:.9f} {c:.9f} {d:.9f}\n".encode()
            for k, ((x, y, z), (a, b, c, d)) in enumerate(zip(poses[:, :3, 3], q))]


@examples(40)
@given(data=st.data())
def test_tum(work, data):
    from stereo_rig.core.trajectory import read_tum
    seed = b"# t x y z qx qy qz qw\n" + b"".join(data.draw(window(_tum_lines(), 12)))
    traj = run_file_parser("tum", read_tum, work / "traj.tum", data.draw(mutated(seed)))
    if not isinstance(traj, Exception):
        assert np.isfinite(traj.position_m).all() and np.all(np.diff(traj.t_s) > 0)
        assert np.allclose(np.linalg.norm(traj.quat_xyzw, axis=1), 1.0)


@examples(40)
@given(data=st.data())
def test_kitti_poses(work, data):
    from stereo_rig.core.trajectory import read_kitti_poses
    seed = b"".join(data.draw(window(seed_lines(f"{KITTI}/poses.txt"), 12)))
    poses = run_file_parser("kitti poses", read_kitti_poses, work / "poses.txt", data.draw(mutated(seed)))
    if not isinstance(poses, Exception):
        assert np.isfinite(poses).all()
        assert np.allclose(poses[:, :3, :3] @ np.transpose(poses[:, :3, :3], (0, 2, 1)), np.eye(3), atol=0.02)


# ------------------------------------------------------------------------------------------------- images

@examples(40)
@pytest.mark.parametrize("name", ["underwater/stereopi_berm1/pairs/left_01.png", "stereo/middlebury/tsukuba/disp_left.pgm"])
@given(data=st.data())
def test_image(work, name, data):
    from recon.images import read_image
    raw = shared(name).read_bytes()
    run_file_parser("image", read_image, work / f"image{shared(name).suffix}", data.draw(mutated(raw, lines=False)))


# ------------------------------------------------------------------------------------------------- DataFlash, tlog

@examples(8)
@pytest.mark.parametrize("name,cut", [("ardusub/surface_small/small.BIN", 60_000),
                                      ("ardusub/surface_small/small.tlog", 60_000)])
@given(data=st.data())
def test_autopilot_log(work, name, cut, data):
    from visnav.importers.dataflash import read_dataflash
    from visnav.importers.tlog import read_tlog
    read = read_dataflash if name.endswith(".BIN") else read_tlog
    raw = shared(name).read_bytes()[:cut]
    if name not in _WARM:                  # pymavlink's first message decoding imports its dialect: seconds
        _WARM.add(name)
        (work / f"warm{shared(name).suffix}").write_bytes(raw)
        read(work / f"warm{shared(name).suffix}", 1025.0)
    run_file_parser("autopilot log", read, work / f"log{shared(name).suffix}", data.draw(mutated(raw, lines=False)),
                    1025.0)


_WARM: set = set()
