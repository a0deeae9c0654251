"""The transport layer on loopback, one test per kind: a link opened from its spec talks both ways to the
device side (an emulator serving replies), times out when nothing comes, and ends when the device goes away."""
import time

import pytest

from visnav.devices.emulators import PtyEmulator, TcpEmulator, UdpEmulator
from visnav.devices.transports import LinkClosed, LinkError, SerialLink, TcpLink, UdpLink, open_link


def _shout(data: bytes) -> bytes:
    return data.upper()


def _read_all(link, size, timeout_s=2.0):
    data, deadline = b"", time.monotonic() + timeout_s
    while len(data) < size and time.monotonic() < deadline:
        data += link.read(0.1)
    return data


def _round_trip(link, device):
    link.write(b"ping360 ")
    link.write(b"and a50")
    assert _read_all(link, 15) == b"PING360 AND A50"
    started = time.monotonic()
    assert link.read(0.1) == b""                                         # nothing more: a time-out, not an end
    assert time.monotonic() - started >= 0.09
    assert device.sent_bytes == 15 and device.error is None


def test_tcp_link():
    device = TcpEmulator().serve(_shout)
    host, port = device.address
    link = open_link(f"tcp://{host}:{port}", max_idle_s=0.5)
    assert isinstance(link, TcpLink)
    _round_trip(link, device)
    device.close()
    with pytest.raises(LinkClosed, match="closed the connection"):
        link.read(1.0)
    assert list(link.chunks()) == []
    link.close()


def test_udp_link():
    with UdpEmulator().serve(_shout) as device:
        host, port = device.address
        short = open_link(f"udp:{host}:{port}")                        # `visnav sonar live udp:HOST:PORT`
        assert isinstance(short, UdpLink) and short.sock.getpeername() == (host, port)
        short.close()
        link = open_link(f"udp://{host}:{port}")
        _round_trip(link, device)
        link.close()


def test_udp_listening_link_gets_one_line_per_datagram():
    link = UdpLink("127.0.0.1", 0, listen=True, line_per_datagram=True, max_idle_s=0.5)
    UdpEmulator(link.address).start([(0.0, b"1.0,2.0"), (0.0, b"3.0\n")]).wait()
    assert [data for _, data in link.chunks()] == [b"1.0,2.0\n", b"3.0\n"]      # then 0.5 s idle: the end
    link.close()


def test_serial_link_on_a_pseudo_terminal():
    device = PtyEmulator().serve(_shout)
    link = open_link(device.port_name, 115200, max_idle_s=0.5)
    assert isinstance(link, SerialLink) and link.port.baudrate == 115200
    _round_trip(link, device)
    device.close()
    with pytest.raises(LinkClosed):
        link.read(1.0)
    link.close()


@pytest.mark.parametrize("spec", ["tcp://localhost", "udp://:9092", "udp://host:port", "tcp:"])
def test_a_bad_network_spec_says_what_is_expected(spec):
    with pytest.raises(LinkError, match=f"{spec[:3]}://HOST:PORT"):
        open_link(spec)


def test_a_serial_port_that_does_not_exist_is_an_os_error():
    with pytest.raises(OSError, match="/dev/no-such-port: cannot open the serial port"):
        open_link("/dev/no-such-port")
