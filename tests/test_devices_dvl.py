"""Water Linked A50 readers: real logs, the vendor's serial examples, bad input with positions."""
import itertools
import json
import math

import numpy as np
import pytest

from stereo_rig.dive.dvl import Beam, JsonStreamParser, read_dvl_jsonl, velocity_message
from visnav.devices.dvl_a50 import (SerialSentenceParser, crc8, format_sentence, read_dvl_serial, wru_sentences,
                                    wrz_sentence)

A50_LOGS = ("circle_2021-05-28.jsonl", "still_60s.jsonl", "no_bottom_lock.jsonl")


def _distinct(path):
    """The lines of a real log with consecutive repeats removed, decoded independently of the reader."""
    lines = [line for line in path.read_bytes().split(b"\n") if line.strip()]
    return lines, [json.loads(k) for k, _ in itertools.groupby(lines)]


@pytest.mark.parametrize("name", A50_LOGS)
def test_real_a50_log_keeps_every_report_and_flags_invalid(shared_data, name):
    path = shared_data / "dvl" / "a50_tcp_json" / name
    lines, reports = _distinct(path)
    log = read_dvl_jsonl(path, start_time_s=1000.0)
    assert len(log.velocity) == len(reports)
    assert log.stats.counts["duplicate"] == len(lines) - len(reports)
    assert set(log.stats.counts) <= {"duplicate"}
    truth_valid = np.array([r["velocity_valid"] for r in reports])
    np.testing.assert_array_equal(log.valid, truth_valid)
    v = log.velocity_m_s
    sent = np.array([[r["vx"], r["vy"], r["vz"]] for r in reports], dtype=float)
    np.testing.assert_allclose(v[truth_valid], sent[truth_valid])
    assert np.isnan(v[~truth_valid]).all()   # invalid: never a zero velocity
    # timing reconstructed from `time` (ms since the previous report)
    assert log.t_s[0] == 1000.0
    np.testing.assert_allclose(np.diff(log.t_s), [r["time"] * 1e-3 for r in reports[1:]], rtol=0, atol=1e-9)
    assert {r.time_source for r in log.velocity} == {"reconstructed"}
    alt = log.altitude_m
    assert np.all(np.isnan(alt[[r["altitude"] < 0 for r in reports]]))
    assert len(log.velocity[0].beams) == 4 and isinstance(log.velocity[0].beams[0], Beam)


def test_real_logs_validity_counts(shared_data):
    folder = shared_data / "dvl" / "a50_tcp_json"
    assert read_dvl_jsonl(folder / "no_bottom_lock.jsonl").valid.sum() == 0
    circle = read_dvl_jsonl(folder / "circle_2021-05-28.jsonl")
    assert 0 < (~circle.valid).sum() < len(circle.velocity) // 5
    assert np.nanmax(np.linalg.norm(circle.velocity_m_s, axis=1)) < 1.0  # an ROV driven in a circle


def test_crc8_check_value():
    assert crc8(b"123456789") == 0xF4  # the catalogue check value of CRC-8 (poly 0x07)


def test_vendor_serial_examples_all_checksums_valid(shared_data):
    path = shared_data / "dvl" / "a50_serial" / "vendor_doc_examples.txt"
    lines = [line for line in path.read_bytes().splitlines() if line.strip()]
    for line in lines:
        body, _, checksum = line.rpartition(b"*")
        assert crc8(body) == int(checksum, 16)
    log = read_dvl_serial(path)
    assert "bad_checksum" not in log.stats.counts and "garbage" not in log.stats.counts
    n = {c: sum(line.startswith(c.encode()) for line in lines) for c in ("wrz", "wrx", "wru", "wrt", "wrp")}
    assert len(log.velocity) == n["wrz"] + n["wrx"]
    assert len(log.transducers) == n["wru"] + 4 * n["wrt"]
    wrz = log.velocity[0]
    np.testing.assert_allclose(wrz.velocity_m_s, [0.12, -0.4, 2.0])
    assert wrz.valid and wrz.altitude_m == 1.3 and wrz.covariance.shape == (3, 3) and wrz.time_source == "validity"
    wrx_invalid = [r for r in log.velocity if not r.valid]
    assert len(wrx_invalid) == 3 and all(np.isnan(r.velocity_m_s).all() for r in wrx_invalid)
    # the document's four wrp examples repeat two time stamps: the repeats are flagged, not used
    assert len(log.dead_reckoning) == 2 and log.stats.counts["time_not_increasing"] == 2


def _good(i, t0=1_700_000_000.0):
    beams = tuple(Beam(k, 0.01, 2.0, -30.0, -90.0, True) for k in range(4))
    return velocity_message(t0 + 0.1 * i, [0.1 * i, 0.0, 0.01], True, 2.0, 0.002, np.eye(3) * 1e-6, beams, 0.1)


def _jsonl(objs):
    return b"".join(o if isinstance(o, bytes) else json.dumps(o).encode() + b"\n" for o in objs)


def test_json_bad_input_counted_with_positions_good_kept():
    bad_nan = dict(_good(4), vx=float("nan"))
    mm_per_s = dict(_good(6), vx=250.0)                 # mm/s sent as m/s
    back = _good(7)
    back["time_of_validity"] = _good(1)["time_of_validity"]
    items = [_good(0), json.dumps(_good(1)).encode()[:80] + b"\n", _good(2), _good(2), b"\x00\xff\xfe garbage\n",
             _good(3), bad_nan, _good(5), mm_per_s, back, _good(8),
             {"type": "position_local", "ts": 5.0, "x": 1, "y": 2, "z": 3, "std": 0.1, "roll": 1, "pitch": 2,
              "yaw": 3, "status": 0, "format": "json_v3.1"}]
    data = _jsonl(items)
    parser = JsonStreamParser("test")
    reports = parser.feed(data) + parser.finish()
    velocity = [r for r in reports if hasattr(r, "velocity_m_s")]
    assert [round(r.velocity_m_s[0], 6) for r in velocity] == [0.0, 0.2, 0.3, 0.5, 0.8]
    assert len(reports) - len(velocity) == 1
    counts = parser.stats.counts
    assert counts == {"truncated_json": 1, "duplicate": 1, "garbage": 1, "nan_field": 1,
                      "implausible_velocity": 1, "time_not_increasing": 1}
    starts = np.cumsum([0] + [len(_jsonl([o])) for o in items])
    where = {s.reason: (s.line, s.byte_offset) for s in parser.stats.skips}
    for reason, index in [("truncated_json", 1), ("duplicate", 3), ("garbage", 4), ("nan_field", 6),
                          ("implausible_velocity", 8), ("time_not_increasing", 9)]:
        assert where[reason] == (index + 1, starts[index]), reason
    assert all(r.time_source == "validity" for r in velocity)


def test_json_chunked_feed_equals_whole_and_line_endings():
    data = _jsonl([_good(i) for i in range(6)]).replace(b"\n", b"\r\n")
    whole = JsonStreamParser()
    expected = [r.t_s for r in whole.feed(data)]
    rng = np.random.default_rng(1)
    cuts = sorted(rng.choice(len(data), 25, replace=False))
    chunked = JsonStreamParser()
    got = [r.t_s for a, b in zip([0, *cuts], [*cuts, len(data)]) for r in chunked.feed(data[a:b])]
    assert got == expected and len(got) == 6
    assert chunked.stats.skips == [] and chunked.stats.kept == 6


def test_host_time_and_velocity_message_round_trip(tmp_path):
    msgs = [dict(_good(i), host_time_s=50.0 + i) for i in range(3)]
    for m in msgs:
        del m["time_of_validity"]
    invalid = velocity_message(0.0, [0.3, 0.3, 0.3], False, math.nan, 2.5, since_last_s=0.2)
    del invalid["time_of_validity"]
    path = tmp_path / "dvl.jsonl"
    path.write_bytes(_jsonl(msgs + [dict(invalid, host_time_s=60.0)]))
    log = read_dvl_jsonl(path)
    np.testing.assert_allclose(log.t_s, [50, 51, 52, 60])
    assert list(log.valid) == [True, True, True, False]
    assert invalid["vx"] == 0.0 and invalid["altitude"] == -1.0   # as the device sends it ...
    assert np.isnan(log.velocity_m_s[3]).all() and math.isnan(log.altitude_m[3])  # ... read as unknown
    np.testing.assert_allclose(log.velocity[1].covariance, np.eye(3) * 1e-6)


def test_serial_bad_input_and_sentence_round_trip():
    msgs = [_good(i) for i in range(4)]
    wrz = [wrz_sentence(m) for m in msgs]
    broken = bytearray(wrz[1])
    broken[6] = ord("9") if broken[6] != ord("9") else ord("8")
    stream = (wrz[0] + b"".join(wru_sentences(msgs[0])) + bytes(broken) + b"\x13\x88\xfe" + wrz[2]
              + b"\xff\x00junk\r\n" + b"wrz,0.1,0.2\r\n" + wrz[3] + wrz[3])
    parser = SerialSentenceParser("serial")
    items = parser.feed(stream)
    velocity = [r for r in items if hasattr(r, "velocity_m_s")]
    np.testing.assert_allclose([r.velocity_m_s[0] for r in velocity], [0.0, 0.2, 0.3], atol=1e-3)
    np.testing.assert_allclose([r.t_s for r in velocity], [msgs[i]["time_of_validity"] * 1e-6 for i in (0, 2, 3)])
    beams = [r for r in items if hasattr(r, "beam")]
    assert len(beams) == 4 and beams[0].t_s == velocity[0].t_s and beams[0].beam.distance_m == 2.0
    assert parser.stats.counts == {"bad_checksum": 1, "garbage": 2, "missing_checksum": 1, "duplicate": 1}
    garbage_prefix = [s for s in parser.stats.skips if s.reason == "garbage"][0]
    assert garbage_prefix.line == 7
    assert garbage_prefix.byte_offset == len(wrz[0]) + sum(map(len, wru_sentences(msgs[0]))) + len(broken)


def test_format_sentence_matches_vendor_checksum():
    body = "wrx,112.83,0.007,0.017,0.006,0.000,0.93,y,0"
    assert format_sentence(body) == body.encode() + b"*d2\r\n"   # the vendor document's example


def test_host_time_going_backwards_is_flagged_and_one_chunk_is_spaced():
    msgs = [_good(i) for i in range(4)]
    for m in msgs:
        del m["time_of_validity"]
    parser = JsonStreamParser()
    first = parser.feed(_jsonl(msgs[:2]), host_time_s=10.0)          # one chunk: spaced by `time` (0.1 s)
    assert [r.t_s for r in first] == pytest.approx([10.0, 10.1])
    assert parser.feed(_jsonl(msgs[2:3]), host_time_s=9.0) == []     # the host clock went backwards
    assert parser.stats.counts == {"time_not_increasing": 1}
    assert [r.t_s for r in parser.feed(_jsonl(msgs[3:]), host_time_s=11.0)] == [11.0]


def test_a_burst_read_late_keeps_every_report_in_order():
    msgs = [_good(i) for i in range(5)]
    for m in msgs:
        del m["time_of_validity"]
    parser = JsonStreamParser()
    burst = parser.feed(_jsonl(msgs[:3]), host_time_s=10.0)          # a late reader gets three at once
    after = parser.feed(_jsonl(msgs[3:4]), host_time_s=10.05)         # the next one, before 10.2 s
    later = parser.feed(_jsonl(msgs[4:]), host_time_s=12.0)
    assert [r.t_s for r in burst + after + later] == pytest.approx([10.0, 10.1, 10.2, 10.3, 12.0])
    assert parser.stats.counts == {}


def test_fuzzed_real_log_never_crashes_and_accounts_for_every_line(shared_data):
    lines = (shared_data / "dvl" / "a50_tcp_json" / "circle_2021-05-28.jsonl").read_bytes().split(b"\n")[:200]
    rng = np.random.default_rng(7)
    fuzzed = []
    for line in lines:
        b = bytearray(line)
        if b and rng.random() < 0.3:
            for _ in range(rng.integers(1, 4)):
                b[rng.integers(len(b))] = rng.integers(256)
        fuzzed.append(bytes(b).replace(b"\n", b" ").replace(b"\r", b" "))
    parser = JsonStreamParser()
    reports = parser.feed(b"\n".join(fuzzed) + b"\n")
    nonblank = sum(1 for f in fuzzed if f.strip())
    assert parser.stats.kept == len(reports) and parser.stats.kept + parser.stats.skipped == nonblank
    assert all(r.valid == np.isfinite(r.velocity_m_s).all() for r in reports)
    assert all(np.linalg.norm(r.velocity_m_s) <= 5.0 for r in reports if r.valid)


def test_one_report_with_a_wrong_time_costs_only_itself(tmp_path):
    """Found by fuzzing: a host_time_s years ahead (a flipped digit) made every later report of the file
    "time_not_increasing"; a file's order is decided once it is read."""
    times = [100.0, 100.2, 900.4, 100.6, 100.8]
    lines = [json.dumps({**velocity_message(t, [0.1, 0, 0], True, 2.0, 0.001), "time_of_validity": None,
                         "host_time_s": t}) for t in times]
    path = tmp_path / "dvl.jsonl"
    path.write_text("\n".join(lines) + "\n")
    log = read_dvl_jsonl(path)
    assert log.t_s.tolist() == [100.0, 100.2, 100.6, 100.8]
    assert log.stats.counts == {"time_not_increasing": 1} and log.stats.skips[0].line == 3
    assert log.stats.kept == 4
