"""Blue Robotics Ping protocol frames and the Ping360 messages: encode, decode, and a streaming parser.

A frame (little-endian throughout): b"BR", u16 payload length, u16 message id, u8 source id, u8 destination
id, the payload, then a u16 checksum, the sum of every preceding byte of the frame modulo 2**16.
The device's rules (ticks, ranges, angles, limits) are in visnav.sonar.device.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np

from visnav.sonar.device import GRAD_PER_TURN, SOUND_SPEED_M_S, range_m, sample_ranges_m
from stereo_rig.core.errors import VisnavError

START = b"BR"
HEADER_SIZE = 8
CHECKSUM_SIZE = 2
MAX_PAYLOAD = 8192               # longer claimed payloads are rejected at once as lying lengths
HOST_ID = 0                      # source id of the commands we send
DEVICE_ID = 2                    # source id a Ping360 replies with (as in the real log)

ACK, NACK = 1, 2
DEVICE_DATA, AUTO_DEVICE_DATA = 2300, 2301
RESET, TRANSDUCER, AUTO_TRANSMIT, MOTOR_OFF = 2600, 2601, 2602, 2903
MESSAGE_NAMES = {ACK: "ack", NACK: "nack", DEVICE_DATA: "device_data", AUTO_DEVICE_DATA: "auto_device_data",
                 RESET: "reset", TRANSDUCER: "transducer", AUTO_TRANSMIT: "auto_transmit", MOTOR_OFF: "motor_off"}

# Payload layouts (after the 8-byte header). device_data / auto_device_data end with u16 data_length + data.
_DEVICE_DATA = struct.Struct("<BBHHHHHH")          # mode, gain, angle, tx duration, sample period, freq, n, data_length
_AUTO_DEVICE_DATA = struct.Struct("<BBHHHHHHBBHH")  # ..., freq, start, stop, num_steps, delay, n, data_length
_TRANSDUCER = struct.Struct("<BBHHHHHBB")          # mode, gain, angle, tx duration, sample period, freq, n, transmit, 0
_AUTO_TRANSMIT = struct.Struct("<BBHHHHHHBB")      # mode, gain, tx duration, period, freq, n, start, stop, steps, delay
_RESET = struct.Struct("<BB")                      # bootloader, reserved
_HEADER = struct.Struct("<2sHHBB")
_LENGTH_ID = struct.Struct("<HHBB")
_U16 = struct.Struct("<H")
FIXED_PAYLOAD = {TRANSDUCER: _TRANSDUCER.size, AUTO_TRANSMIT: _AUTO_TRANSMIT.size, RESET: _RESET.size, MOTOR_OFF: 0,
                 ACK: 2}
# message id -> (size of the fixed part, offset of its u16 data_length): the payload must be fixed part + data_length
VARIABLE_PAYLOAD = {DEVICE_DATA: (_DEVICE_DATA.size, 12), AUTO_DEVICE_DATA: (_AUTO_DEVICE_DATA.size, 18)}


class ProtocolError(VisnavError):
    """A frame or message that breaks the protocol; `kind` names the fault, `offset` is its byte offset."""

    def __init__(self, kind: str, message: str, offset: int = 0):
        super().__init__(f"byte {offset}: {kind}: {message}")
        self.kind, self.detail, self.offset = kind, message, offset


@dataclass(frozen=True)
class Frame:
    """One checksum-verified frame; `offset` is the byte offset of its b"BR" in the stream it came from."""
    message_id: int
    payload: bytes
    src_id: int = HOST_ID
    dst_id: int = 0
    offset: int = 0

    @property
    def name(self) -> str:
        return MESSAGE_NAMES.get(self.message_id, f"message {self.message_id}")

    def to_bytes(self) -> bytes:
        return encode_frame(self.message_id, self.payload, self.src_id, self.dst_id)


def checksum(data) -> int:
    """The Ping checksum of `data` (bytes-like): the sum of its bytes modulo 2**16."""
    return int(np.frombuffer(data, np.uint8).sum(dtype=np.uint64)) & 0xFFFF


def encode_frame(message_id: int, payload: bytes = b"", src_id: int = HOST_ID, dst_id: int = 0) -> bytes:
    """A complete frame: header, payload and checksum."""
    body = _HEADER.pack(START, len(payload), message_id, src_id, dst_id) + bytes(payload)
    return body + _U16.pack(checksum(body))


def decode_frame(data: bytes, offset: int = 0) -> Frame:
    """The one frame that `data` holds exactly; ProtocolError (at byte `offset` + position) if it is not one."""
    if len(data) < HEADER_SIZE + CHECKSUM_SIZE or data[:2] != START:
        kind = "truncated" if data[:2] == START else "no frame start"
        raise ProtocolError(kind, f"{len(data)} bytes do not start a frame", offset)
    length, message_id, src_id, dst_id = _LENGTH_ID.unpack_from(data, 2)
    if HEADER_SIZE + length + CHECKSUM_SIZE != len(data) or _length_lies(message_id, length, data, 0):
        raise ProtocolError("bad length", f"{MESSAGE_NAMES.get(message_id, message_id)} claims a {length}-byte "
                            f"payload in a {len(data)}-byte frame", offset)
    expected = checksum(memoryview(data)[:-CHECKSUM_SIZE])
    got = _U16.unpack_from(data, len(data) - CHECKSUM_SIZE)[0]
    if got != expected:
        raise ProtocolError("bad checksum", f"checksum {got:#06x}, bytes sum to {expected:#06x}", offset)
    return Frame(message_id, bytes(data[HEADER_SIZE:-CHECKSUM_SIZE]), src_id, dst_id, offset)


def _length_lies(message_id: int, length: int, buf, start: int) -> bool:
    """Whether a frame at `start` of `buf` claims a payload length its own message layout contradicts (the
    fixed size of a command, or fixed part + data_length of device data; needs the fixed part to be in `buf`)."""
    if FIXED_PAYLOAD.get(message_id, length) != length:
        return True
    if message_id in VARIABLE_PAYLOAD:
        fixed, at = VARIABLE_PAYLOAD[message_id]
        if length < fixed:
            return True
        if len(buf) >= start + HEADER_SIZE + fixed:
            return fixed + _U16.unpack_from(buf, start + HEADER_SIZE + at)[0] != length
    return False


# ---------------------------------------------------------------------------------------------- Ping360 messages

@dataclass(frozen=True)
class DeviceData:
    """One Ping360 scan line (device_data 2300 or auto_device_data 2301): echo intensities `data` (uint8,
    sample i centred at (i + 0.5) x range_m / number_of_samples from the head) along the beam at `angle_grad`."""
    mode: int
    gain_setting: int
    angle_grad: int
    transmit_duration_us: int
    sample_period_ticks: int
    transmit_frequency_khz: int
    number_of_samples: int
    data: np.ndarray = field(repr=False)

    def range_m(self, sound_speed_m_s: float = SOUND_SPEED_M_S) -> float:
        return range_m(self.sample_period_ticks, self.number_of_samples, sound_speed_m_s)

    def sample_ranges_m(self, sound_speed_m_s: float = SOUND_SPEED_M_S) -> np.ndarray:
        """Range (m) of the centre of each sample."""
        return sample_ranges_m(self.sample_period_ticks, len(self.data), sound_speed_m_s)

    def encode(self, src_id: int = DEVICE_ID, dst_id: int = 0) -> bytes:
        """This scan line as a device_data (2300) frame."""
        return encode_device_data(self.angle_grad, self.data, mode=self.mode, gain_setting=self.gain_setting,
                                  transmit_duration_us=self.transmit_duration_us,
                                  sample_period_ticks=self.sample_period_ticks,
                                  transmit_frequency_khz=self.transmit_frequency_khz, src_id=src_id, dst_id=dst_id)


def encode_device_data(angle_grad: int, data, *, mode: int = 1, gain_setting: int = 0,
                       transmit_duration_us: int = 11, sample_period_ticks: int = 88,
                       transmit_frequency_khz: int = 750, src_id: int = DEVICE_ID, dst_id: int = 0) -> bytes:
    """A device_data (2300) frame carrying the samples `data` (number_of_samples = len(data); values other than
    uint8 are rounded and clipped to 0..255)."""
    data = np.asarray(data)
    if data.dtype != np.uint8:
        data = np.clip(np.rint(data), 0, 255).astype(np.uint8)
    samples = data.tobytes()
    payload = _DEVICE_DATA.pack(mode, gain_setting, angle_grad, transmit_duration_us, sample_period_ticks,
                                transmit_frequency_khz, len(samples), len(samples)) + samples
    return encode_frame(DEVICE_DATA, payload, src_id, dst_id)


def decode_device_data(frame: Frame) -> DeviceData:
    """The scan line of a device_data or auto_device_data frame, checked: ProtocolError (at the frame's offset)
    for a message of another kind, a data length that disagrees, an angle >= 400 grad or zero samples."""
    if frame.message_id not in VARIABLE_PAYLOAD:
        raise ProtocolError("not a scan line", f"{frame.name} is not device data", frame.offset)
    layout = _DEVICE_DATA if frame.message_id == DEVICE_DATA else _AUTO_DEVICE_DATA
    if len(frame.payload) < layout.size:
        raise ProtocolError("bad length", f"{len(frame.payload)}-byte {frame.name} payload", frame.offset)
    fields = layout.unpack_from(frame.payload)
    mode, gain, angle, duration, period, frequency = fields[:6]
    n, data_length = fields[-2:]
    data = np.frombuffer(frame.payload, np.uint8, offset=layout.size)
    if data_length != len(data):
        raise ProtocolError("bad length", f"data_length {data_length}, {len(data)} data bytes", frame.offset)
    if angle >= GRAD_PER_TURN:
        raise ProtocolError("angle out of range", f"angle {angle} grad (a turn is {GRAD_PER_TURN})", frame.offset)
    if n == 0 or len(data) == 0:
        raise ProtocolError("zero samples", f"number_of_samples {n}, {len(data)} data bytes", frame.offset)
    if n != len(data):
        raise ProtocolError("bad length", f"number_of_samples {n}, {len(data)} data bytes", frame.offset)
    return DeviceData(mode, gain, angle, duration, period, frequency, n, data)


@dataclass(frozen=True)
class Transducer:
    """A transducer (2601) command: move the head to `angle_grad` and, if `transmit`, ping and reply with
    device_data."""
    angle_grad: int
    mode: int = 1
    gain_setting: int = 0
    transmit_duration_us: int = 11
    sample_period_ticks: int = 88
    transmit_frequency_khz: int = 750
    number_of_samples: int = 1200
    transmit: bool = True


def encode_transducer(angle_grad: int, *, mode: int = 1, gain_setting: int = 0, transmit_duration_us: int = 11,
                      sample_period_ticks: int = 88, transmit_frequency_khz: int = 750,
                      number_of_samples: int = 1200, transmit: bool = True,
                      src_id: int = HOST_ID, dst_id: int = 0) -> bytes:
    """A transducer (2601) command frame."""
    payload = _TRANSDUCER.pack(mode, gain_setting, angle_grad, transmit_duration_us, sample_period_ticks,
                               transmit_frequency_khz, number_of_samples, int(transmit), 0)
    return encode_frame(TRANSDUCER, payload, src_id, dst_id)


def decode_transducer(frame: Frame) -> Transducer:
    """The command of a transducer frame (ProtocolError if it is another message)."""
    if frame.message_id != TRANSDUCER or len(frame.payload) != _TRANSDUCER.size:
        raise ProtocolError("not a transducer command", f"{frame.name}, {len(frame.payload)} bytes", frame.offset)
    mode, gain, angle, duration, period, frequency, n, transmit, _ = _TRANSDUCER.unpack(frame.payload)
    return Transducer(angle, mode, gain, duration, period, frequency, n, bool(transmit))


def encode_auto_transmit(start_angle_grad: int, stop_angle_grad: int, *, num_steps: int = 1, delay_ms: int = 0,
                         mode: int = 1, gain_setting: int = 0, transmit_duration_us: int = 11,
                         sample_period_ticks: int = 88, transmit_frequency_khz: int = 750,
                         number_of_samples: int = 1200, src_id: int = HOST_ID, dst_id: int = 0) -> bytes:
    """An auto_transmit (2602) command: the head scans start..stop by itself, replying with auto_device_data."""
    payload = _AUTO_TRANSMIT.pack(mode, gain_setting, transmit_duration_us, sample_period_ticks,
                                  transmit_frequency_khz, number_of_samples, start_angle_grad, stop_angle_grad,
                                  num_steps, delay_ms)
    return encode_frame(AUTO_TRANSMIT, payload, src_id, dst_id)


def encode_motor_off(src_id: int = HOST_ID, dst_id: int = 0) -> bytes:
    """A motor_off (2903) command: stop the head's motor (it keeps its settings)."""
    return encode_frame(MOTOR_OFF, b"", src_id, dst_id)


def encode_reset(bootloader: bool = False, src_id: int = HOST_ID, dst_id: int = 0) -> bytes:
    """A reset (2600) command, optionally into the bootloader."""
    return encode_frame(RESET, _RESET.pack(int(bootloader), 0), src_id, dst_id)


# ---------------------------------------------------------------------------------------------- streaming parser

@dataclass
class ParseIssue:
    """Bytes a parser skipped: `kind` ("garbage", "bad checksum", "bad length", "truncated", or a message-level
    fault), starting at stream byte `offset`, `size` bytes (the rejected frame plus what was skipped after it)."""
    offset: int
    kind: str
    size: int
    detail: str = ""

    def __str__(self) -> str:
        return f"byte {self.offset}: {self.kind} ({self.size} bytes skipped){': ' + self.detail if self.detail else ''}"


def count_kinds(issues: list[ParseIssue]) -> dict[str, int]:
    """Number of issues of each kind."""
    out: dict[str, int] = {}
    for issue in issues:
        out[issue.kind] = out.get(issue.kind, 0) + 1
    return out


class SkipLedger:
    """The issues of a reader: every skipped byte extends the open issue (the frame or record just rejected),
    or opens a "garbage" one; accepting good data closes it. So the issues' sizes add up to the bytes skipped."""

    def __init__(self):
        self.issues: list[ParseIssue] = []
        self._open: ParseIssue | None = None

    def skip(self, offset: int, size: int) -> None:
        """`size` bytes from stream byte `offset` were skipped."""
        if size <= 0:
            return
        if self._open is None:
            self._open = ParseIssue(offset, "garbage", 0)
            self.issues.append(self._open)
        self._open.size += size

    def reject(self, offset: int, kind: str, detail: str, size: int = 1) -> None:
        """Data starting at `offset` was rejected (its first `size` bytes skipped so far)."""
        self._open = ParseIssue(offset, kind, size, detail)
        self.issues.append(self._open)

    def accept(self) -> None:
        """Good data was read: bytes skipped after it start a new issue."""
        self._open = None

    def counts(self) -> dict[str, int]:
        return count_kinds(self.issues)

    @property
    def bytes_skipped(self) -> int:
        return sum(issue.size for issue in self.issues)


class StreamParser(SkipLedger):
    """Frames out of a byte stream fed in pieces of any size (serial reads, UDP datagrams, log records).

    After garbage, a bad checksum or a length that lies it resynchronises at the next b"BR" after the bad
    frame's start, so no intact frame is lost. Every byte is either in a returned frame or in exactly one
    ParseIssue (in `issues`), so skipped bytes are counted and located."""

    def __init__(self, max_payload: int = MAX_PAYLOAD, start_offset: int = 0):
        super().__init__()
        self.max_payload = max_payload
        self.frames_parsed = 0
        self._buf = bytearray()
        self._base = start_offset      # stream offset of _buf[0]

    def feed(self, data: bytes) -> list[Frame]:
        """The frames completed by `data`."""
        self._buf += data
        return self._parse(final=False)

    def finish(self) -> list[Frame]:
        """End of stream: a frame left incomplete is reported as truncated, and frames after its start recovered."""
        frames = self._parse(final=True)
        self.accept()
        return frames

    def _skip(self, start: int, stop: int) -> None:
        self.skip(self._base + start, stop - start)

    def _reject(self, at: int, kind: str, detail: str) -> None:
        self.reject(self._base + at, kind, detail)

    def _parse(self, final: bool) -> list[Frame]:
        buf, frames, i = self._buf, [], 0
        while True:
            j = buf.find(START, i)
            if j < 0:
                keep = len(buf) - 1 if (not final and buf[-1:] == START[:1]) else len(buf)
                self._skip(i, keep)
                i = keep
                break
            self._skip(i, j)
            if len(buf) - j < HEADER_SIZE:
                if not final:
                    i = j
                    break
                self._reject(j, "truncated", f"stream ends {len(buf) - j} bytes into a frame header")
                i = j + 1
                continue
            length, message_id, src_id, dst_id = _LENGTH_ID.unpack_from(buf, j + 2)
            name = MESSAGE_NAMES.get(message_id, f"message {message_id}")
            end = j + HEADER_SIZE + length + CHECKSUM_SIZE
            if length > self.max_payload or _length_lies(message_id, length, buf, j):
                self._reject(j, "bad length", f"{name} claims a {length}-byte payload")
                i = j + 1
                continue
            if end > len(buf):
                if not final:
                    i = j
                    break
                self._reject(j, "truncated", f"{name} of {end - j} bytes cut after {len(buf) - j}")
                i = j + 1
                continue
            got = _U16.unpack_from(buf, end - CHECKSUM_SIZE)[0]
            expected = checksum(buf[j:end - CHECKSUM_SIZE])
            if got != expected:
                self._reject(j, "bad checksum", f"{name}: checksum {got:#06x}, bytes sum to {expected:#06x}")
                i = j + 1
                continue
            frames.append(Frame(message_id, bytes(buf[j + HEADER_SIZE:end - CHECKSUM_SIZE]), src_id, dst_id,
                                self._base + j))
            self.accept()
            i = end
        del buf[:i]
        self._base += i
        self.frames_parsed += len(frames)
        return frames


def parse_bytes(data: bytes, start_offset: int = 0) -> tuple[list[Frame], list[ParseIssue]]:
    """Every frame in `data` (a complete stream) and the issues met on the way."""
    parser = StreamParser(start_offset=start_offset)
    frames = parser.feed(data) + parser.finish()
    return frames, parser.issues
