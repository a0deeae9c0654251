"""Ping Viewer logs: the real sector log read whole, written back byte for byte, damaged copies recovered,
`visnav sonar export` to CSV (and a fan image) with its skip report."""
import csv
import struct
import unicodedata

import numpy as np
import pytest

from visnav.cli import main
from visnav.sonar import protocol as P
from visnav.sonar.device import range_m
from visnav.sonar.fan import fan_image
from visnav.sonar.viewer_log import (MAGIC, ZERO_DIGITS, ScanLineReader, ViewerLogError, ViewerLogHeader,
                                     ViewerLogReader, ViewerLogWriter, format_timestamp, parse_timestamp,
                                     read_viewer_log)

REAL_LOG = "sonar/ping360_viewer_log/ping360_sector.bin"


def independent_records(raw: bytes):
    """(record offset, message offset, message bytes, timestamp) of a clean log, parsed here without our code."""
    pos, out = 0, []

    def qstring():
        nonlocal pos
        n = struct.unpack_from(">I", raw, pos)[0]
        pos += 4 + n
        return raw[pos - n:pos]
    qstring()
    pos += 4
    for _ in range(5):
        qstring()
    pos += 8
    while pos < len(raw):
        start = pos
        stamp = qstring().decode("utf-16-be")
        n = struct.unpack_from(">I", raw, pos)[0]
        out.append((start, pos + 4, raw[pos + 4:pos + 4 + n], stamp))
        pos += 4 + n
    return out


@pytest.fixture
def real_log(shared_data):
    path = shared_data / REAL_LOG
    return path, path.read_bytes()


def test_real_log_every_message_verifies(real_log):
    path, raw = real_log
    expected = independent_records(raw)
    header, records, issues = read_viewer_log(path)
    assert issues == []
    assert header.sensor_type == 2 and header.version == 1
    assert [(r.offset, r.frame.offset) for r in records] == [(s, m) for s, m, _, _ in expected]
    for record, (_, _, message, stamp) in zip(records, expected):
        assert sum(message[:-2]) % 65536 == struct.unpack("<H", message[-2:])[0]
        assert record.frame.to_bytes() == message
        assert abs(record.time_s - parse_timestamp(stamp)) < 1e-9
    lines = [P.decode_device_data(r.frame) for r in records]
    assert all(200 <= line.angle_grad <= 252 and line.number_of_samples == len(line.data) for line in lines)
    assert np.all(np.diff([r.time_s for r in records]) >= 0)


def test_writer_reproduces_the_real_log_byte_for_byte(real_log, tmp_path):
    path, raw = real_log
    header, records, _ = read_viewer_log(path)
    out = tmp_path / "copy.bin"
    with ViewerLogWriter(out, hash=header.hash, date=header.date, tag=header.tag, os_name=header.os_name,
                         os_version=header.os_version) as writer:
        for record in records:
            writer.write(record.time_s, record.frame.to_bytes())
    assert out.read_bytes() == raw


def damage(raw: bytes, records):
    """The real log with a flipped data byte, a record whose length field lies, garbage between two records
    and its last record cut in half; returns the damaged bytes and the offsets of the damaged records."""
    data = bytearray(raw)
    data[records[10][1] + 100] ^= 0xFF                              # bad checksum in record 10
    struct.pack_into(">I", data, records[30][1] - 4, 5000)           # record 30 claims 5000 message bytes
    mid = records[50][0]
    cut = records[-1][1] + len(records[-1][2]) // 2
    data = data[:mid] + bytes(range(50)) + data[mid:cut]
    return bytes(data), mid


def damaged_copy(raw: bytes, folder):
    """`damage` written to folder/damaged.bin: (its path, the real log's records, the garbage's offset)."""
    expected = independent_records(raw)
    data, mid = damage(raw, expected)
    bad = folder / "damaged.bin"
    bad.write_bytes(data)
    return bad, expected, mid


@pytest.mark.parametrize("chunk", [64, 1 << 20])
def test_damaged_copy_keeps_every_intact_message(real_log, tmp_path, chunk):
    bad, expected, mid = damaged_copy(real_log[1], tmp_path)
    reader = ViewerLogReader(bad, chunk_bytes=chunk)
    got = list(reader)
    shift = lambda off: off + 50 if off >= mid else off
    intact = [shift(s) for k, (s, _, _, _) in enumerate(expected) if k not in (10, 30, len(expected) - 1)]
    assert [r.offset for r in got] == intact
    kinds = {(i.kind, i.offset) for i in reader.issues}
    assert ("bad checksum", expected[10][0]) in kinds
    assert ("garbage", mid) in kinds
    assert ("truncated", shift(expected[-1][0])) in kinds
    assert any(i.offset == expected[30][0] for i in reader.issues)
    used = sum(r.frame.offset - r.offset + len(r.frame.payload) + 10 for r in got)
    assert used + sum(i.size for i in reader.issues) == bad.stat().st_size - reader._data_offset


def test_scan_line_checks_in_a_log(tmp_path):
    log = tmp_path / "bad_lines.bin"
    good = P.encode_device_data(10, np.arange(20, dtype=np.uint8))
    angle_bad = bytearray(good)
    struct.pack_into("<H", angle_bad, 10, 400)
    angle_bad[-2:] = struct.pack("<H", P.checksum(angle_bad[:-2]))
    with ViewerLogWriter(log) as writer:
        writer.write(0.0, good)
        writer.write(0.1, bytes(angle_bad))
        writer.write(0.2, P.encode_device_data(11, np.zeros(0, np.uint8)))
        writer.write(0.3, P.encode_motor_off())
        writer.write(0.4, P.encode_device_data(12, np.arange(20, dtype=np.uint8)))
    reader = ScanLineReader(log)
    lines = list(reader)
    assert [(line.time_s, line.data.angle_grad) for line in lines] == [(0.0, 10), (0.4, 12)]
    assert reader.counts() == {"angle out of range": 1, "zero samples": 1}
    assert reader.other == {"motor_off": 1}
    offsets = [r.offset for r in ViewerLogReader(log)]
    assert [i.offset for i in reader.issues] == offsets[1:3]


def test_not_a_log_is_a_clear_error(tmp_path):
    path = tmp_path / "x.bin"
    path.write_bytes(b"\x00\x00\x00\x04\x00h\x00i" + bytes(40))
    with pytest.raises(ViewerLogError, match="not a Ping Viewer log"):
        ViewerLogReader(path)
    path.write_bytes(b"")
    with pytest.raises(ViewerLogError, match="header ends"):
        ViewerLogReader(path)


def test_timestamps_round_trip():
    for t in (0.0, 0.001, 59.999, 3600 * 5 + 61.25):
        assert abs(parse_timestamp(format_timestamp(t)) - t) < 5e-4
    with pytest.raises(ValueError):
        format_timestamp(-1)


def read_csv(path):
    rows = list(csv.reader(open(path)))
    return rows[0], rows[1:]


def test_export_cli_on_the_real_log(real_log, tmp_path, capsys):
    path, raw = real_log
    out, png = tmp_path / "log.csv", tmp_path / "fan.png"
    assert main(["sonar", "export", str(path), "--csv", str(out), "--png", str(png)]) == 0
    header, rows = read_csv(out)
    expected = [P.decode_device_data(P.decode_frame(m)) for _, _, m, _ in independent_records(raw)]
    assert header[:8] == ["time", "angle_grad", "gain", "transmit_duration_us", "sample_period_ticks",
                          "transmit_frequency_khz", "number_of_samples", "range_m"]
    assert len(rows) == len(expected)
    for row, line in zip(rows, expected):
        assert int(row[1]) == line.angle_grad and int(row[6]) == line.number_of_samples
        assert abs(float(row[7]) - line.sample_period_ticks * 25e-9 * line.number_of_samples * 1500 / 2) < 1e-4
        assert [int(v) for v in row[8:]] == line.data.tolist()
    assert f"{len(expected)} scan lines exported" in capsys.readouterr().out
    assert png.stat().st_size > 1000


def test_export_cli_reports_damage_with_offsets(real_log, tmp_path, capsys):
    bad, expected, mid = damaged_copy(real_log[1], tmp_path)
    assert main(["sonar", "export", str(bad), "--csv", str(tmp_path / "d.csv")]) == 0
    _, rows = read_csv(tmp_path / "d.csv")
    assert len(rows) == len(expected) - 3
    text = capsys.readouterr().out
    assert f"byte {expected[10][0]}: bad checksum" in text and f"byte {mid}: garbage (50 bytes" in text


def test_export_cli_error_for_a_file_that_is_not_a_log(tmp_path, capsys):
    path = tmp_path / "x.bin"
    path.write_bytes(bytes(100))
    assert main(["sonar", "export", str(path), "--csv", str(tmp_path / "x.csv")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "x.bin" in err[0]


def test_map_of_a_folder_that_is_not_a_dive_is_one_line_naming_it(tmp_path, capsys):
    assert main(["sonar", "map", str(tmp_path), "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(tmp_path) in err[0] and "dive.toml" in err[0]

def test_fan_image_puts_echoes_at_their_angle_and_range():
    step_m = range_m(100, 1, 1500.0)
    lines = []
    for angle in range(0, 400, 2):
        data = np.zeros(200, np.uint8)
        data[150 if angle == 100 else 50] = 255       # 100 grad = +y (right): a far echo there
        lines.append(P.DeviceData(1, 0, angle, 10, 100, 750, 200, data))
    image, m_per_px = fan_image(lines, size_px=401, crop=False)
    rows, cols = np.nonzero(image == 255)
    x_m, y_m = (200 - rows) * m_per_px, (cols - 200) * m_per_px
    r = np.hypot(x_m, y_m)
    far = r > 100 * step_m
    assert far.any() and np.all(np.abs(np.degrees(np.arctan2(y_m[far], x_m[far])) - 90) < 2)
    assert np.allclose(r[far], 150.5 * step_m, atol=2 * m_per_px)
    assert np.allclose(r[~far], 50.5 * step_m, atol=2 * m_per_px)


def test_a_log_written_with_default_header_parses_independently(tmp_path):
    path = tmp_path / "new.bin"
    frames = [P.encode_device_data(a, np.full(30, a // 2, np.uint8)) for a in range(0, 400, 40)]
    with ViewerLogWriter(path, flush_each=False) as writer:
        for k, frame in enumerate(frames):
            writer.write(0.25 * k, frame)
    records = independent_records(path.read_bytes())
    assert [m for _, _, m, _ in records] == frames
    assert [parse_timestamp(s) for _, _, _, s in records] == [0.25 * k for k in range(len(frames))]


def test_times_go_on_past_a_day(tmp_path):
    path = tmp_path / "long.bin"
    times = [86399.5, 86400.25, 90000.0]               # the stamps read 23:59:59.500, 00:00:00.250, 01:00:00.000
    with ViewerLogWriter(path) as writer:
        for t in times:
            writer.write(t, P.encode_device_data(1, np.ones(5, np.uint8)))
    assert [format_timestamp(t) for t in times][1] == "00:00:00.250"
    assert [r.time_s for r in ViewerLogReader(path)] == times


# --- logs from other machines: every digit script, header variant and OS string Ping Viewer writes ---------

PERSIAN, ARABIC_INDIC = "\u06f0", "\u0660"
ZEROS = {"ascii": "0", "persian": PERSIAN, "arabic-indic": ARABIC_INDIC, "devanagari": "\u0966",
         "fullwidth": "\uff10"}
# Header fields as Ping Viewer builds fill them (QSysInfo::prettyProductName and productVersion; the short
# product types as some builds and tools write them). "windows-2.1.0" has the header of the Persian logs of
# issue 17, whose first record is at byte 212.
HEADERS = {
    "windows-2.1.0": dict(hash="36168c2", date="2022-03-07T11:50:10-03:00", tag="2.1.0",
                          os_name="Windows 10 Version 2009", os_version="10"),
    "linux": dict(hash="5c0a4c1", date="2021-02-10T09:12:44+00:00", tag="", os_name="Ubuntu 20.04.2 LTS",
                  os_version="20.04"),
    "macos": dict(hash="e1f2a3b", date="2020-06-01T15:00:00-03:00", tag="v2.0.4", os_name="macOS Catalina (10.15)",
                  os_version="10.15"),
    "windows": dict(hash="36168c2", date="", tag="", os_name="windows", os_version="10"),
    "osx": dict(hash="x", date="", tag="", os_name="osx", os_version="10.14"),
    "non-ascii": dict(hash="36168c2", date="۱۴۰۰-۱۲-۱۶", tag="", os_name="ویندوز ۱۰", os_version="۱۰"),
}
TIMES = [0.0, 0.001, 2.14, 59.999, 61.5, 3599.25, 3600 * 13 + 0.007]


def messages():
    """Scan lines with distinct payloads and one other message, as (time_s, frame bytes)."""
    frames = [P.encode_device_data(a, np.arange(a, a + 40, dtype=np.uint8)) for a in range(10, 80, 10)]
    frames[3] = P.encode_motor_off()
    return list(zip(TIMES, frames))


def write_log(path, zero="0", header="windows-2.1.0", items=None):
    with ViewerLogWriter(path, zero_digit=zero, flush_each=False, **HEADERS[header]) as writer:
        for t, frame in items if items is not None else messages():
            writer.write(t, frame)
    return path


@pytest.mark.parametrize("header", sorted(HEADERS))
@pytest.mark.parametrize("script", sorted(ZEROS))
def test_every_digit_script_and_header_is_read(tmp_path, script, header):
    zero = ZEROS[script]
    path = write_log(tmp_path / "log.bin", zero, header)
    expected = independent_records(path.read_bytes())
    for _, _, _, stamp in expected:                       # the file holds that script's digits, as Qt 5 writes
        assert {ord(c) - unicodedata.decimal(c) for c in stamp if c not in ":."} == {ord(zero)}
    for chunk in (64, 1 << 20):
        reader = ViewerLogReader(path, chunk_bytes=chunk)
        records = list(reader)
        assert reader.issues == []
        assert [r.offset for r in records] == [s for s, _, _, _ in expected]
        assert [r.frame.to_bytes() for r in records] == [frame for _, frame in messages()]
        assert [r.time_s for r in records] == pytest.approx(TIMES, abs=5e-4)
    assert reader.header == ViewerLogHeader(**HEADERS[header])
    if header == "windows-2.1.0":
        assert records[0].offset == 212


def test_a_null_header_string_reads_as_empty(tmp_path):
    """Qt writes a null QString as length 0xFFFFFFFF (an unset tag in some builds)."""
    path = write_log(tmp_path / "log.bin", PERSIAN, "linux")
    raw = path.read_bytes()
    h = HEADERS["linux"]
    tag_at = 4 + 2 * len(MAGIC) + 4 + 4 + 2 * len(h["hash"]) + 4 + 2 * len(h["date"])
    assert raw[tag_at:tag_at + 4] == bytes(4)
    path.write_bytes(raw[:tag_at] + b"\xff\xff\xff\xff" + raw[tag_at + 4:])
    reader = ViewerLogReader(path)
    assert reader.header.tag == "" and reader.header.os_name == h["os_name"]
    assert len(list(reader)) == len(TIMES) and reader.issues == []


@pytest.mark.parametrize("zero", [PERSIAN, ARABIC_INDIC])
@pytest.mark.parametrize("chunk", [64, 1 << 20])
def test_damage_in_a_persian_digit_log_is_skipped_and_counted(tmp_path, zero, chunk):
    items = [(0.125 * k, P.encode_device_data(k % 400, np.full(300, k % 256, np.uint8))) for k in range(60)]
    raw = write_log(tmp_path / "clean.bin", zero, "windows-2.1.0", items).read_bytes()
    expected = independent_records(raw)
    data, mid = damage(raw, expected)
    # a record start in that script whose message is junk: found, rejected, and reading resumes after it
    fake = struct.pack(">I", 24) + format_timestamp(1.0, zero).encode("utf-16-be") + struct.pack(">I", 5) + b"junk!"
    at = expected[40][0]                                  # between records 39 and 40, before the garbage
    data = data[:at] + fake + data[at:]
    bad = tmp_path / "damaged.bin"
    bad.write_bytes(data)
    reader = ViewerLogReader(bad, chunk_bytes=chunk)
    got = list(reader)
    shift = lambda off: off + (len(fake) if off >= at else 0) + (50 if off >= mid else 0)
    kept = [k for k in range(len(expected)) if k not in (10, 30, len(expected) - 1)]
    assert [r.offset for r in got] == [shift(expected[k][0]) for k in kept]
    assert [r.time_s for r in got] == [items[k][0] for k in kept]
    assert [r.frame.to_bytes() for r in got] == [items[k][1] for k in kept]
    kinds = {(i.kind, i.offset) for i in reader.issues}
    assert ("bad checksum", expected[10][0]) in kinds and ("garbage", mid + len(fake)) in kinds
    assert ("no frame start", at) in kinds and any(i.offset == expected[30][0] for i in reader.issues)
    assert ("truncated", shift(expected[-1][0])) in kinds
    used = sum(r.frame.offset - r.offset + len(r.frame.payload) + 10 for r in got)
    assert used + sum(i.size for i in reader.issues) == bad.stat().st_size - reader._data_offset


def test_timestamps_in_other_scripts():
    assert format_timestamp(3600 * 13 + 62.14, PERSIAN) == "۱۳:۰۱:۰۲.۱۴۰"
    assert format_timestamp(2.5, ARABIC_INDIC) == "٠٠:٠٠:٠٢.٥٠٠"
    assert parse_timestamp("۱۳:۰۱:۰۲.۱۴۰") == pytest.approx(3600 * 13 + 62.14)
    assert parse_timestamp("٠٠:٠٠:٠٢.٥٠٠") == 2.5
    for zero in ZERO_DIGITS:
        assert parse_timestamp(format_timestamp(45296.789, zero)) == pytest.approx(45296.789)
    assert len(ZERO_DIGITS) > 30 and {"0", PERSIAN, ARABIC_INDIC, "\uff10"} <= set(ZERO_DIGITS)
    for text in ("1:00:00.000", "00:00:00,000", "۰۰:۰۰:۰۰.۰۰", "aa:bb:cc.ddd"):
        with pytest.raises(ValueError):
            parse_timestamp(text)
    with pytest.raises(ViewerLogError, match="zero digit '1'"):
        format_timestamp(1.0, "1")
    with pytest.raises(ViewerLogError, match="zero digit"):
        ViewerLogWriter("/nonexistent/x.bin", zero_digit="x")


def test_a_log_without_header_is_a_clear_error(tmp_path):
    path = tmp_path / "old.bin"
    frame = P.encode_motor_off()
    path.write_bytes(struct.pack(">I", 24) + "12:30:01.250".encode("utf-16-be") + struct.pack(">I", len(frame)) + frame)
    with pytest.raises(ViewerLogError, match="old.bin: starts with a record") as err:
        ViewerLogReader(path)
    assert "older than the log header" in str(err.value)


def test_export_cli_on_a_persian_digit_log(tmp_path, capsys):
    """`visnav sonar export` on a Persian-digit log writes the same rows as on its ASCII twin."""
    items = [(0.2 * k, P.encode_device_data(k * 3, np.arange(k, k + 50, dtype=np.uint8))) for k in range(30)]
    rows = {}
    for script in ("ascii", "persian"):
        log = write_log(tmp_path / f"{script}.bin", ZEROS[script], "windows-2.1.0", items)
        assert main(["sonar", "export", str(log), "--csv", str(tmp_path / f"{script}.csv")]) == 0
        assert "30 scan lines exported" in capsys.readouterr().out
        rows[script] = read_csv(tmp_path / f"{script}.csv")[1]
    assert rows["persian"] == rows["ascii"]
    assert [float(r[0]) for r in rows["persian"]] == pytest.approx([t for t, _ in items], abs=5e-4)
    assert [int(r[1]) for r in rows["persian"]] == [3 * k for k in range(30)]
    assert [int(v) for v in rows["persian"][7][8:]] == list(range(7, 57))


def test_a_lying_header_string_length_is_refused_without_reading_it(tmp_path):
    """Found by fuzzing: a header string claiming 134 MB (a flipped bit in its length) was read into memory before
    its length was checked."""
    path = tmp_path / "log.bin"
    path.write_bytes(struct.pack(">I", 1 << 27 | 52) + MAGIC.encode("utf-16-be") + b"\x00" * 64)
    with pytest.raises(ViewerLogError, match="identification is not a string of 134217780 bytes"):
        import tracemalloc
        tracemalloc.start()
        try:
            ViewerLogReader(path)
        finally:
            peak = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
            assert peak < 1 << 20
