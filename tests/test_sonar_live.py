"""Live acquisition against the emulated Ping360: on a pseudo-terminal pair through pyserial, on UDP loopback,
with damaged replies, into a Ping Viewer log and CSV; scan settings."""
import csv

import numpy as np
import pytest

from visnav.cli import main
from visnav.sonar import protocol as P
from visnav.devices.emulators import PtyEmulator, UdpEmulator
from visnav.devices.transports import LinkError, SerialLink, UdpLink, open_link
from visnav.sonar.device import SonarSettingsError
from visnav.sonar.emulator import Ping360Emulator, tank_echo
from visnav.sonar.live import Ping360, ScanSettings, acquire
from visnav.sonar.viewer_log import ScanLineReader, ViewerLogWriter, read_viewer_log

SETTINGS = ScanSettings(range_m=4.0, number_of_samples=400, start_grad=0, stop_grad=399, step_grad=8)


def test_emulator_answers_commands():
    emu = Ping360Emulator()
    reply = emu.respond(P.encode_transducer(123, sample_period_ticks=200, number_of_samples=300))
    frames, issues = P.parse_bytes(reply)
    line = P.decode_device_data(frames[0])
    assert not issues and (line.angle_grad, line.number_of_samples, line.sample_period_ticks) == (123, 300, 200)
    np.testing.assert_array_equal(line.data, tank_echo(123, line.sample_ranges_m()))
    assert emu.respond(P.encode_transducer(50, transmit=False)) == b"" and emu.angle_grad == 50
    ack = P.parse_bytes(emu.respond(P.encode_motor_off()))[0][0]
    assert ack.message_id == P.ACK and ack.payload == P.MOTOR_OFF.to_bytes(2, "little")


def run_acquisition(link, tmp_path, lines=30, timeout_s=0.5):
    log, out = tmp_path / "live.bin", tmp_path / "live.csv"
    sonar = Ping360(link, timeout_s=timeout_s)
    with ViewerLogWriter(log) as writer, open(out, "w") as csv_file:
        stats = acquire(sonar, SETTINGS, lines=lines, log=writer, csv=csv_file)
    link.close()
    return sonar, stats, log, out


def check_recorded(log, out, lines):
    expected_angles = [a for a, _ in zip(SETTINGS.angles(), range(lines))]
    recorded = list(ScanLineReader(log))
    assert [r.data.angle_grad for r in recorded] == expected_angles
    rows = list(csv.reader(open(out)))[1:]
    assert [int(row[1]) for row in rows] == expected_angles
    times = [r.time_s for r in recorded]
    assert np.all(np.diff(times) >= 0)
    for r in recorded:
        np.testing.assert_array_equal(r.data.data, tank_echo(r.data.angle_grad, r.data.sample_ranges_m()))


def test_serial_acquisition_on_a_pseudo_terminal(tmp_path):
    emu = Ping360Emulator()
    with PtyEmulator().serve(emu.respond) as pty:
        sonar, stats, log, out = run_acquisition(SerialLink(pty.port_name), tmp_path)
    assert stats.lines == 30 and sonar.timeouts == 0 and sonar.issues == []
    check_recorded(log, out, 30)
    assert emu.commands[-1].message_id == P.MOTOR_OFF


def test_udp_acquisition_on_loopback(tmp_path):
    with UdpEmulator().serve(Ping360Emulator().respond) as udp:
        host, port = udp.address
        sonar, stats, log, out = run_acquisition(open_link(f"udp:{host}:{port}"), tmp_path)
    assert stats.lines == 30 and sonar.timeouts == 0
    check_recorded(log, out, 30)


def test_damaged_replies_are_counted_and_retried(tmp_path):
    def fault(index, frame):
        if index % 5 == 1:                            # bad checksum
            frame = bytearray(frame)
            frame[40] ^= 0xFF
            return bytes(frame)
        if index % 5 == 3:                            # garbage before the reply
            return b"\x07\x42garbage" + frame
        return frame

    with PtyEmulator().serve(Ping360Emulator(fault=fault).respond) as pty:
        sonar, stats, log, out = run_acquisition(SerialLink(pty.port_name), tmp_path, lines=20, timeout_s=0.1)
    counts = P.count_kinds(sonar.issues)
    assert stats.lines == 20 and sonar.timeouts == counts["bad checksum"] >= 4
    assert counts["garbage"] >= 4
    check_recorded(log, out, 20)


def test_a_silent_device_times_out():
    udp = UdpLink("127.0.0.1", 9)                     # nothing answers there
    sonar = Ping360(udp, timeout_s=0.05, retries=1)
    with pytest.raises(TimeoutError, match="2 tries"):
        sonar.ping(10, SETTINGS)
    udp.close()


def test_sector_sweeps_back_and_forth():
    angles = ScanSettings(start_grad=100, stop_grad=106, step_grad=2).angles()
    assert [next(angles) for _ in range(9)] == [100, 102, 104, 106, 104, 102, 100, 102, 104]
    full = ScanSettings(step_grad=100).angles()
    assert [next(full) for _ in range(6)] == [0, 100, 200, 300, 0, 100]


def test_settings_are_checked():
    with pytest.raises(SonarSettingsError, match="sample period"):
        ScanSettings(range_m=0.5, number_of_samples=1200).check()
    with pytest.raises(SonarSettingsError, match="sector"):
        ScanSettings(start_grad=300, stop_grad=400).check()
    with pytest.raises(LinkError, match="udp://HOST:PORT"):
        open_link("udp:nowhere")


def test_settings_reproduce_the_real_log(shared_data):
    """The real log's lines (1.98 m at 1500 m/s with 1200 samples) have the period and pulse our rule gives."""
    _, records, _ = read_viewer_log(shared_data / "sonar/ping360_viewer_log/ping360_sector.bin")
    line = P.decode_device_data(records[0].frame)
    settings = ScanSettings(range_m=line.range_m(), number_of_samples=line.number_of_samples)
    assert settings.sample_period_ticks == line.sample_period_ticks
    assert settings.transmit_duration_us == line.transmit_duration_us


def test_live_cli_with_the_emulator(tmp_path, capsys):
    log = tmp_path / "cli.bin"
    assert main(["sonar", "live", "emulator", "--log", str(log), "--lines", "12", "--sector", "10", "20"]) == 0
    assert "12 scan lines" in capsys.readouterr().out
    assert [r.data.angle_grad for r in ScanLineReader(log)] == [10 + i for i in range(11)] + [19]
    assert main(["sonar", "live", "emulator", "--lines", "3"]) == 1
