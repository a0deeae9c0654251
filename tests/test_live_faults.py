"""Faults of live sources: a sender's clock that steps, an aiding source dated far from its receipt, bursts of
garbage, and a serial DVL whose port disappears and returns. The filter keeps running on what remains and each
fault is logged; live streams keep no rows, so hours of them hold no memory."""
from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from stereo_rig.dive.dvl import velocity_message
from stereo_rig.dive.imu import imu_stream
from visnav.devices.emulators import PtyEmulator, UdpEmulator, a50_serial_items, imu_items
from visnav.nav.filter_config import FilterConfig
from visnav.nav.live import LiveNavigator, LiveOptions, run_live

LEVEL = [0.0, 0.0, -9.80665, 0.0, 0.0, 0.0]           # at rest, level: the IMU row's values


def _row(t: float) -> bytes:
    return (f"{t:.6f}," + ",".join(f"{v:g}" for v in LEVEL) + "\n").encode()


def test_a_live_stream_keeps_no_rows():
    stream = imu_stream("imu-udp", live=True)
    for k in range(5000):
        assert len(stream.feed(_row(100.0 + 0.01 * k), 1000.0 + 0.01 * k)) == 1
    assert stream.stats.kept == 5000 and stream.t_s == [] and stream.rows == []


def test_a_sender_clock_step_is_logged_and_taken_out(caplog):
    """100 Hz rows; the sender's clock steps back 30 s, later forward 60 s, and one row's time is garbage (a digit
    hit: 1e6 s ahead). Every row is used, the times go on at 10 ms steps, each step is logged and noted. A burst
    of rows that waited 1 s in a buffer, and a real 1 s gap in the data, are not steps."""
    stream, t_row, received = imu_stream("imu-udp", live=True), 100.0, 1000.0
    times = []

    def send(n, jump=0.0, wait=0.0, burst=False):
        nonlocal t_row, received
        t_row, received = t_row + jump, received + wait
        for _ in range(n):
            t_row += 0.01
            received += 0.0 if burst else 0.01
            times.extend(t for t, _ in stream.feed(_row(t_row), received))

    with caplog.at_level(logging.WARNING):
        send(200)
        send(200, jump=-30.0)
        send(100, jump=60.0)
        send(1, jump=1e6)
        send(100, jump=-1e6)
        send(100, wait=1.0, burst=True)           # one second held in a buffer, then at once
        send(100, jump=1.0, wait=1.0)             # a real gap: nothing sent for a second
    steps = np.diff(times)
    assert len(times) == 801 and stream.stats.kept == 801
    assert np.all(steps > 0) and np.max(steps[steps < 0.5]) < 0.0101 and np.sum(steps > 0.02) == 1   # the gap
    assert stream.clock.steps == 4
    assert caplog.text.count("the sender's clock stepped") == 4 and len(stream.stats.notes) == 4
    assert "stepped -29.990 s" in stream.stats.notes[0]


def test_an_aiding_item_dated_far_from_its_receipt_is_taken_at_its_receipt(caplog):
    """Depth items dated an hour ahead (a source whose clock stepped): without re-dating they would wait for an
    hour in the queue; they are fused at their receipt, logged once, and logged again when the times agree."""
    live = LiveNavigator({}, FilterConfig(init_window_s=0.5))
    with caplog.at_level(logging.WARNING):
        for k in range(400):
            t = 1000.0 + 0.01 * k
            live.add("imu", (t, LEVEL), received_s=t)
            if k % 10 == 0:
                live.add("depth", (t + (3600.0 if k < 300 else 0.0), 2.0), received_s=t)
    assert live.nav.kf.accepted.get("depth", 0) >= 35 and not live._pending
    assert live.redated == {"depth": 30}
    assert "depth: dated +3600.0 s from its receipt" in caplog.text
    assert "depth: its times agree with their receipt again" in caplog.text
    assert live.nav.kf.nav.p_n[2] == pytest.approx(2.0, abs=0.05)


def test_a_serial_dvl_that_disappears_and_returns_and_sends_garbage(tmp_path, caplog):
    """The A50 on a serial port (a pty behind a stable name, as udev gives a USB adapter) sends sentences with
    bursts of garbage, goes away (the adapter unplugged: the pty closes) and comes back on the same name; the IMU
    streams over UDP meanwhile. The loss and the return are logged, the port reopened, the garbage counted and
    the DVL fused before and after; the filter never stops."""
    port_name = tmp_path / "ttyDVL"
    first, second = PtyEmulator(), PtyEmulator()
    os.symlink(first.port_name, port_name)
    start = time.time() + 0.5
    seconds = 3.2
    t_dvl = start + np.arange(0.0, seconds, 0.2)
    reports = [velocity_message(t, [0.3, 0.0, 0.0], True, 3.0, 0.002, np.eye(3) * 1e-5, since_last_s=0.2)
               for t in t_dvl]
    garbage = (0.0, bytes(np.random.default_rng(5).integers(0, 256, 300, dtype=np.uint8)) + b"\n")
    before = list(a50_serial_items(reports[:6]))
    before.insert(3, garbage)
    after = list(a50_serial_items(reports[11:]))
    after.insert(2, garbage)
    t_imu = start + np.arange(0.0, seconds, 0.01)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        receiver = s.getsockname()[1]
    imu = UdpEmulator(("127.0.0.1", receiver))
    os.symlink(second.port_name, tmp_path / "next")

    def devices():
        imu.start(imu_items(t_imu, np.tile(LEVEL[:3], (len(t_imu), 1)), np.zeros((len(t_imu), 3))))
        first.start(before)
        first.wait()
        time.sleep(0.6)
        first.close()                                # unplugged
        time.sleep(0.4)
        os.replace(tmp_path / "next", port_name)     # plugged in again: the same name, another device node
        second.start(after)
    threading.Timer(0.5, devices).start()
    out = tmp_path / "live.tum"
    with caplog.at_level(logging.WARNING):
        run_live(LiveOptions(out, dvl_serial=str(port_name), imu_udp=str(receiver), idle_s=1.0, stale_s=0.4),
                 FilterConfig(init_window_s=0.5))
    second.close()
    assert "dvl: stopped" in caplog.text and "dvl: resumed after" in caplog.text
    summary = json.loads(out.with_name("live.nav.json").read_text())
    dvl = summary["inputs"]["dvl"]
    assert dvl["skipped"].get("garbage", 0) >= 2
    assert summary["accepted_updates"].get("dvl", 0) >= 8
    from stereo_rig.core.trajectory import read_tum
    traj = read_tum(out)
    assert np.max(np.diff(traj.t_s)) < 0.2 and traj.t_s[-1] - traj.t_s[0] > seconds - 1.0     # never stopped


def _started_live_nav(out: Path) -> tuple[subprocess.Popen, UdpEmulator]:
    """`visnav nav --live` in a subprocess on an IMU streaming level rows over UDP (for two minutes), once its
    filter has started: (the process, the IMU emulator)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    nav = subprocess.Popen([sys.executable, "-m", "visnav.cli", "nav", "--live", "--imu-udp", str(port), "--out",
                            str(out)], cwd=Path(__file__).resolve().parents[1], stderr=subprocess.PIPE, text=True)
    t = time.time() + np.arange(0.0, 120.0, 0.01)
    imu = UdpEmulator(("127.0.0.1", port)).start(imu_items(t, np.tile(LEVEL[:3], (len(t), 1)), np.zeros((len(t), 3))))
    while "the filter started" not in nav.stderr.readline():
        assert nav.poll() is None
    return nav, imu


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_or_sigterm_ends_a_live_run_with_its_trajectory_written(tmp_path, sig):
    """`visnav nav --live` stopped as a user (Ctrl-C) or a service manager (SIGTERM, `docker stop`) stops it
    while its IMU still streams: exit 0, the trajectory up to then written."""
    out = tmp_path / "live.tum"
    nav, imu = _started_live_nav(out)
    time.sleep(1.5)
    nav.send_signal(sig)
    _, err = nav.communicate(timeout=30)
    imu.sock.close()                                 # ends its playing thread (close() would play it all first)
    assert nav.returncode == 0 and "stopped (Ctrl-C or SIGTERM): writing what was navigated" in err, err
    from stereo_rig.core.trajectory import read_tum
    traj = read_tum(out)
    assert traj.t_s[-1] - traj.t_s[0] > 1.0 and out.with_name("live.nav.json").is_file()
    assert not list(tmp_path.glob("live.partial-*.tum"))     # the run's record, superseded by its outputs


def test_a_live_run_killed_outright_leaves_its_record_but_the_last_second(tmp_path):
    """SIGKILL (a power cut) on `visnav nav --live`: no outputs, but TRAJ.partial-START.tum holds every pose up to
    the last second, readable as TUM."""
    out = tmp_path / "live.tum"
    nav, imu = _started_live_nav(out)
    started = time.time()
    time.sleep(3.0)
    nav.kill()
    nav.wait(30)
    imu.sock.close()
    from stereo_rig.core.trajectory import read_tum
    records = list(tmp_path.glob("live.partial-*.tum"))
    assert not out.exists() and len(records) == 1
    traj = read_tum(records[0])
    assert traj.t_s[0] <= started + 0.5 and traj.t_s[-1] >= started + 3.0 - 1.5     # lost: the last second at most
    assert len(traj) >= 15
