"""Live links on loopback: emulators writing real protocol bytes, our transports and parsers reading them,
and a MAVLink round trip to a listener standing in for ArduSub."""
import math
import socket
import time

import numpy as np
import pytest

from stereo_rig.dive.dvl import Beam, JsonStreamParser, read_dvl_jsonl, velocity_message
from stereo_rig.dive.imu import imu_stream
from visnav.devices.dvl_a50 import SerialSentenceParser
from visnav.devices.emulators import (PtyEmulator, TcpEmulator, UdpEmulator, a50_json_items, a50_serial_items,
                                      imu_items, replay_a50_log)
from visnav.devices.mavlink_out import MavlinkListener, MavlinkOut, confidence_from_fom
from visnav.devices.transports import LiveMux, SerialLink, TcpLink, UdpLink, reports


def _messages(n, t0=None):
    """n A50 reports from a DVL whose clock is set (now, as the receiver's; default) or starts at t0."""
    t0 = time.time() if t0 is None else t0
    beams = tuple(Beam(k, 0.02 * k, 1.5 + 0.1 * k, -40.0, -95.0, True) for k in range(4))
    out = []
    for i in range(n):
        valid = i % 5 != 3
        out.append(velocity_message(t0 + 0.125 * i, [0.2 + 0.01 * i, -0.05, 0.01], valid, 1.5 if valid else math.nan,
                                    0.003, np.diag([1e-6, 1e-6, 4e-6]), beams, 0.125, latency_s=0.02))
    return out


def test_tcp_replay_of_real_log_matches_file_reader(shared_data, tmp_path):
    lines = (shared_data / "dvl" / "a50_tcp_json" / "circle_2021-05-28.jsonl").read_bytes().split(b"\n")[:80]
    log_path = tmp_path / "part.jsonl"
    log_path.write_bytes(b"\n".join(lines) + b"\n")
    emulator = TcpEmulator()
    items = list(replay_a50_log(log_path, speed=0))
    items.insert(10, (0.0, items[10][1][:60] + b"\n"))     # a report cut short on the wire
    emulator.start(items)
    source = TcpLink(*emulator.address, max_idle_s=2.0)
    parser = JsonStreamParser("tcp")
    got = [r for r in reports(source, parser)]
    source.close()
    emulator.wait()
    expected = read_dvl_jsonl(log_path)
    assert len(got) == len(expected.velocity)
    np.testing.assert_array_equal([r.valid for r in got], expected.valid)
    np.testing.assert_allclose(np.array([r.velocity_m_s for r in got]), expected.velocity_m_s)
    assert parser.stats.counts["truncated_json"] == 1
    assert parser.stats.counts["duplicate"] == expected.stats.counts["duplicate"]
    assert all(r.time_source == "host" for r in got)


def test_tcp_generated_reports_use_time_of_validity():
    messages = _messages(12)
    emulator = TcpEmulator().start(a50_json_items(messages, speed=0))
    source = TcpLink(*emulator.address, max_idle_s=2.0)
    got = list(reports(source, JsonStreamParser()))
    source.close()
    np.testing.assert_allclose([r.t_s for r in got], [m["time_of_validity"] * 1e-6 for m in messages])
    assert [r.valid for r in got] == [m["velocity_valid"] for m in messages]


def test_serial_pty_sentences_with_garbage_and_bad_checksum():
    messages = _messages(10)
    items = list(a50_serial_items(messages, speed=0))
    good = items[4][1]
    corrupted = good.replace(b"wrz,0.240", b"wrz,0.250", 1)      # a bit flip: the checksum no longer matches
    items[4] = (0.0, corrupted)
    items.insert(2, (0.0, b"\x00\x13\xff\xaa noise \x11\n"))
    emulator = PtyEmulator()
    source = SerialLink(emulator.port_name, max_idle_s=1.0)
    emulator.start(items)
    parser = SerialSentenceParser("pty")
    got = list(reports(source, parser))
    emulator.close()
    source.close()
    velocity = [r for r in got if hasattr(r, "velocity_m_s")]
    kept = [m for i, m in enumerate(messages) if i != 4]
    assert len(velocity) == len(kept)
    np.testing.assert_allclose([r.t_s for r in velocity], [m["time_of_validity"] * 1e-6 for m in kept])
    for r, m in zip(velocity, kept):
        assert r.valid == m["velocity_valid"]
        if r.valid:
            np.testing.assert_allclose(r.velocity_m_s, [m["vx"], m["vy"], m["vz"]], atol=5e-4)
    assert parser.stats.counts["bad_checksum"] == 1 and parser.stats.counts["garbage"] == 1
    assert sum(hasattr(r, "beam") for r in got) == 4 * len(messages)   # the wru lines of the bad wrz are intact


def test_imu_over_udp():
    receiver = UdpLink("127.0.0.1", 0, listen=True, line_per_datagram=True, max_idle_s=1.0)
    t = 1000.0 + 0.01 * np.arange(50)
    accel = np.tile([0.0, 0.0, -9.81], (50, 1))
    gyro = np.tile([0.0, 0.0, 0.1], (50, 1))
    items = list(imu_items(t, accel, gyro, speed=0))
    items.insert(20, (0.0, b"1000.195,0,0,-9.81,0,0,57.3\n"))   # deg/s where rad/s are expected
    UdpEmulator(receiver.address).start(items).wait()
    stream = imu_stream("udp", live=True)
    rows = list(reports(receiver, stream))
    receiver.close()
    assert [r[0] for r in rows] == pytest.approx(list(t))
    assert stream.stats.counts == {"implausible_rate": 1}


def _free_udp_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_mavlink_round_trip():
    port = _free_udp_port()
    listener = MavlinkListener(f"udpin:127.0.0.1:{port}")
    out = MavlinkOut(f"udpout:127.0.0.1:{port}")
    try:
        out.heartbeat()
        out.speed_estimate(1_767_225_600.25, [0.5, -0.25, 0.05], np.diag([1e-4, 2e-4, 3e-4]))
        out.position_delta(1_767_225_600.5, 0.125, [0.0625, -0.03125, 0.0], [0.0, 0.0, 0.01],
                           confidence_from_fom(0.1))
        got = listener.receive(("VISION_SPEED_ESTIMATE", "VISION_POSITION_DELTA"), 2)
    finally:
        out.close()
        listener.close()
    by_type = {m.get_type(): m for m in got}
    speed = by_type["VISION_SPEED_ESTIMATE"]
    assert speed.usec == 1_767_225_600_250_000
    assert (speed.x, speed.y, speed.z) == pytest.approx((0.5, -0.25, 0.05))
    assert speed.covariance[0] == pytest.approx(1e-4) and speed.covariance[8] == pytest.approx(3e-4)
    delta = by_type["VISION_POSITION_DELTA"]
    assert delta.time_delta_usec == 125_000
    assert list(delta.position_delta) == pytest.approx([0.0625, -0.03125, 0.0])
    assert list(delta.angle_delta) == pytest.approx([0.0, 0.0, 0.01])
    assert delta.confidence == pytest.approx(75.0)
    assert speed.get_srcComponent() == 197


def test_live_mux_dvl_on_pty_and_imu_on_udp():
    messages = _messages(6)
    dvl = PtyEmulator()
    imu_rx = UdpLink("127.0.0.1", 0, listen=True, line_per_datagram=True, max_idle_s=1.0)
    mux = LiveMux()
    mux.add("dvl", SerialLink(dvl.port_name, max_idle_s=1.0), SerialSentenceParser())
    mux.add("imu", imu_rx, imu_stream(live=True))
    t = 2000.0 + 0.01 * np.arange(30)
    dvl.start(a50_serial_items(messages, speed=50.0))
    UdpEmulator(imu_rx.address).start(imu_items(t, np.zeros((30, 3)) - [0, 0, 9.81], np.zeros((30, 3)), speed=50.0))
    got = list(mux.items(idle_s=3.0))
    dvl.close()
    mux.close()
    names = [n for n, item in got if n == "imu"]
    velocity = [item for n, item in got if n == "dvl" and hasattr(item, "velocity_m_s")]
    assert len(names) == 30 and len(velocity) == 6
