"""Ping protocol frames and Ping360 messages: encoding against the vendor package, the streaming parser's
recovery from garbage, bad checksums, lying lengths and cut streams, and the checks on scan lines."""
import struct

import numpy as np
import pytest
from brping import definitions
from brping.pingmessage import PingMessage

from visnav.sonar import protocol as P


def scan_frame(angle, n=50, seed=0, **kw):
    data = np.random.default_rng(seed + angle).integers(0, 256, n, dtype=np.uint8)
    return P.encode_device_data(angle, data, **kw), data


def stream_of(count, n=50):
    frames = [scan_frame(a, n)[0] for a in range(count)]
    offsets = np.cumsum([0] + [len(f) for f in frames])[:-1]
    return frames, list(offsets)


def test_device_data_matches_the_vendor_package_both_ways():
    frame, data = scan_frame(123, n=300, gain_setting=2, transmit_duration_us=40, sample_period_ticks=222,
                             transmit_frequency_khz=740)
    vendor = PingMessage(msg_data=bytearray(frame))
    assert vendor.verify_checksum() and vendor.message_id == definitions.PING360_DEVICE_DATA
    assert (vendor.angle, vendor.gain_setting, vendor.transmit_duration, vendor.sample_period,
            vendor.transmit_frequency, vendor.number_of_samples) == (123, 2, 40, 222, 740, 300)
    assert bytes(vendor.data) == data.tobytes()
    line = P.decode_device_data(P.decode_frame(frame))
    assert (line.angle_grad, line.gain_setting, line.transmit_duration_us, line.sample_period_ticks,
            line.transmit_frequency_khz, line.number_of_samples) == (123, 2, 40, 222, 740, 300)
    np.testing.assert_array_equal(line.data, data)
    assert line.encode() == frame


def test_commands_match_the_vendor_package():
    msg = PingMessage(definitions.PING360_TRANSDUCER)
    for name, value in dict(mode=1, gain_setting=1, angle=77, transmit_duration=30, sample_period=100,
                            transmit_frequency=750, number_of_samples=600, transmit=1, reserved=0).items():
        setattr(msg, name, value)
    msg.pack_msg_data()
    ours = P.encode_transducer(77, gain_setting=1, transmit_duration_us=30, sample_period_ticks=100,
                               number_of_samples=600)
    assert ours == bytes(msg.msg_data)
    assert P.decode_transducer(P.decode_frame(ours)) == P.Transducer(77, 1, 1, 30, 100, 750, 600, True)
    for frame, msg_id in ((P.encode_motor_off(), definitions.PING360_MOTOR_OFF),
                          (P.encode_reset(), definitions.PING360_RESET),
                          (P.encode_auto_transmit(10, 20), definitions.PING360_AUTO_TRANSMIT)):
        vendor = PingMessage(msg_data=bytearray(frame))
        assert vendor.message_id == msg_id and vendor.verify_checksum()


def test_checksum_is_the_byte_sum_and_a_flipped_byte_is_caught():
    frame, _ = scan_frame(5)
    assert struct.unpack("<H", frame[-2:])[0] == sum(frame[:-2]) % 65536
    bad = bytearray(frame)
    bad[30] ^= 0x01
    with pytest.raises(P.ProtocolError) as err:
        P.decode_frame(bytes(bad), offset=1000)
    assert err.value.kind == "bad checksum" and err.value.offset == 1000


@pytest.mark.parametrize("chunk", [1, 7, 100, 10_000])
def test_parser_reads_a_clean_stream_in_any_chunks(chunk):
    frames, offsets = stream_of(20)
    data = b"".join(frames)
    parser = P.StreamParser()
    got = []
    for i in range(0, len(data), chunk):
        got += parser.feed(data[i:i + chunk])
    got += parser.finish()
    assert [f.offset for f in got] == offsets
    assert [f.to_bytes() for f in got] == frames
    assert parser.issues == []


def test_parser_skips_garbage_and_reports_where():
    frames, _ = stream_of(6)
    junk = b"\x00BRB" + bytes(range(40))          # includes a false start
    data = frames[0] + frames[1] + junk + b"".join(frames[2:])
    got, issues = P.parse_bytes(data)
    assert [f.to_bytes() for f in got] == frames
    # the false start inside the junk is rejected as a frame of its own; together they cover the junk exactly
    assert issues[0].kind == "garbage" and issues[0].offset == len(frames[0]) + len(frames[1])
    assert sum(i.size for i in issues) == len(junk)


def test_parser_counts_bad_checksums_and_keeps_the_neighbours():
    frames, offsets = stream_of(8)
    data = bytearray(b"".join(frames))
    for k in (2, 5):
        data[offsets[k] + 30] ^= 0xFF
    got, issues = P.parse_bytes(bytes(data))
    assert [f.offset for f in got] == [o for k, o in enumerate(offsets) if k not in (2, 5)]
    assert [(i.kind, i.offset, i.size) for i in issues] == [("bad checksum", offsets[k], len(frames[k]))
                                                           for k in (2, 5)]


@pytest.mark.parametrize("claimed", [0, 13, 40, 51, 63, 500, 60_000])
def test_parser_catches_lying_lengths_without_losing_the_next_frames(claimed):
    frames, offsets = stream_of(5)
    data = bytearray(b"".join(frames))
    struct.pack_into("<H", data, offsets[1] + 2, claimed)
    got, issues = P.parse_bytes(bytes(data))
    assert [f.offset for f in got] == [o for k, o in enumerate(offsets) if k != 1]
    assert len(issues) == 1 and issues[0].offset == offsets[1] and issues[0].kind in ("bad length", "bad checksum")
    assert issues[0].kind == "bad length"          # device_data's own data_length contradicts every lie
    assert issues[0].size == len(frames[1])


def test_parser_reports_a_stream_cut_mid_frame_and_accounts_for_every_byte():
    frames, offsets = stream_of(4)
    data = b"".join(frames)[:offsets[3] + 25]
    parser = P.StreamParser()
    got = parser.feed(data[:offsets[3] + 10])
    assert len(got) == 3                             # the cut frame waits for more bytes
    got += parser.feed(data[offsets[3] + 10:]) + parser.finish()
    assert len(got) == 3
    assert [(i.kind, i.offset, i.size) for i in parser.issues] == [("truncated", offsets[3], 25)]
    assert sum(len(f.payload) + 10 for f in got) + parser.bytes_skipped == len(data)


def test_lying_command_length_is_rejected_without_waiting_for_more_bytes():
    cmd = bytearray(P.encode_transducer(10))
    struct.pack_into("<H", cmd, 2, 15)               # a transducer payload is 14 bytes
    parser = P.StreamParser()
    got = parser.feed(bytes(cmd) + P.encode_motor_off())
    assert [(f.message_id, f.offset) for f in got] == [(P.MOTOR_OFF, len(cmd))]
    assert [(i.kind, i.offset, i.size) for i in parser.issues] == [("bad length", 0, len(cmd))]


def test_random_damage_never_loses_an_intact_frame():
    rng = np.random.default_rng(3)
    frames, offsets = stream_of(60)
    data = bytearray(b"".join(frames))
    damaged = set(rng.choice(60, 12, replace=False).tolist())
    for k in damaged:
        data[offsets[k] + int(rng.integers(0, len(frames[k])))] ^= int(rng.integers(1, 256))
    got, issues = P.parse_bytes(bytes(data))
    intact = {offsets[k] for k in range(60) if k not in damaged}
    assert intact <= {f.offset for f in got}
    assert sum(len(f.payload) + 10 for f in got) + sum(i.size for i in issues) == len(data)


@pytest.mark.parametrize("field,value,kind", [("angle", 400, "angle out of range"),
                                              ("angle", 65535, "angle out of range"),
                                              ("n", 0, "zero samples"), ("n", 49, "bad length")])
def test_scan_line_checks(field, value, kind):
    data = np.arange(50, dtype=np.uint8)
    payload = bytearray(P.decode_frame(P.encode_device_data(10, data)).payload)
    struct.pack_into("<H", payload, 2 if field == "angle" else 10, value)
    frame = P.decode_frame(P.encode_frame(P.DEVICE_DATA, bytes(payload)), offset=77)
    with pytest.raises(P.ProtocolError) as err:
        P.decode_device_data(frame)
    assert err.value.kind == kind and err.value.offset == 77


def test_zero_length_data_is_zero_samples():
    frame = P.decode_frame(P.encode_device_data(10, np.zeros(0, np.uint8)))
    with pytest.raises(P.ProtocolError, match="zero samples"):
        P.decode_device_data(frame)


def test_a_long_lying_length_of_an_unknown_message_is_resolved_at_the_end_of_the_stream():
    frames, offsets = stream_of(3)
    liar = bytearray(P.encode_frame(5, b"\x01\x02"))
    struct.pack_into("<H", liar, 2, 3000)            # claims more than the rest of the stream
    parser = P.StreamParser()
    assert parser.feed(bytes(liar) + b"".join(frames)) == []     # waits for its 3000 bytes
    got = parser.finish()
    assert [f.offset for f in got] == [len(liar) + o for o in offsets]
    assert [(i.kind, i.offset, i.size) for i in parser.issues] == [("truncated", 0, len(liar))]


def test_auto_device_data_from_the_vendor_package_decodes():
    msg = PingMessage(definitions.PING360_AUTO_DEVICE_DATA)
    values = dict(mode=1, gain_setting=0, angle=399, transmit_duration=20, sample_period=90, transmit_frequency=750,
                  start_angle=0, stop_angle=399, num_steps=1, delay=0, number_of_samples=4, data_length=4)
    for name, value in values.items():
        setattr(msg, name, value)
    msg.data = bytearray([9, 8, 7, 6])
    msg.pack_msg_data()
    frame = P.decode_frame(bytes(msg.msg_data))
    line = P.decode_device_data(frame)
    assert (line.angle_grad, line.sample_period_ticks, line.data.tolist()) == (399, 90, [9, 8, 7, 6])
