"""An emulated Ping360 for tests and demos: answers transducer commands with device_data. Serve it on a
pseudo-terminal pair (what a USB serial adapter looks like) or on UDP loopback (what an Ethernet bridge looks
like) with the device side of the transport layer: ``PtyEmulator().serve(Ping360Emulator().respond)``
(visnav.devices.emulators).

The echo at each angle comes from a callable `echo(angle_grad, ranges_m) -> intensities (0..255)`; the default
is a circular tank wall off-centre from the head. `fault(reply_index, frame_bytes) -> bytes` may damage
replies to test the host's recovery.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from visnav.sonar.device import GRAD_PER_TURN, SOUND_SPEED_M_S, grad_to_rad, sample_ranges_m
from visnav.sonar.protocol import (ACK, DEVICE_ID, MOTOR_OFF, NACK, RESET, TRANSDUCER, Frame, StreamParser,
                                   decode_transducer, encode_device_data, encode_frame)

Echo = Callable[[int, np.ndarray], np.ndarray]
Fault = Callable[[int, bytes], bytes]


def tank_echo(angle_grad: int, ranges_m: np.ndarray, wall_radius_m: float = 3.0,
              head_offset_m: tuple[float, float] = (0.8, -0.4)) -> np.ndarray:
    """Echo of a circular wall of radius `wall_radius_m` around a head at `head_offset_m` (x, y) from the
    tank's centre, seen at `angle_grad`: a bright peak at the wall's range on a weak, range-decaying floor."""
    theta = grad_to_rad(angle_grad)
    u = np.array([np.cos(theta), np.sin(theta)])
    p = np.asarray(head_offset_m)
    b = p @ u                                            # |p + r u| = R  ->  r = -b + sqrt(b^2 - |p|^2 + R^2)
    wall_m = -b + np.sqrt(b * b - p @ p + wall_radius_m ** 2)
    peak = 220 * np.exp(-0.5 * ((ranges_m - wall_m) / 0.03) ** 2)
    floor = 30 * np.exp(-ranges_m / 2.0)
    return np.clip(peak + floor, 0, 255).astype(np.uint8)


class Ping360Emulator:
    """The device side of the protocol: `respond(bytes) -> bytes` is the whole behaviour."""

    def __init__(self, echo: Echo = tank_echo, *, device_id: int = DEVICE_ID, fault: Fault | None = None,
                 sound_speed_m_s: float = SOUND_SPEED_M_S):
        self.echo, self.device_id, self.fault = echo, device_id, fault
        self.sound_speed_m_s = sound_speed_m_s
        self.angle_grad = 0
        self.commands: list[Frame] = []
        self.replies_sent = 0
        self._parser = StreamParser()

    def respond(self, data: bytes) -> bytes:
        """The bytes the device sends back after receiving `data`."""
        out = b""
        for frame in self._parser.feed(data):
            self.commands.append(frame)
            reply = self._reply(frame)
            if reply:
                if self.fault is not None:
                    reply = self.fault(self.replies_sent, reply)
                self.replies_sent += 1
                out += reply
        return out

    def _reply(self, frame: Frame) -> bytes:
        if frame.message_id == TRANSDUCER:
            cmd = decode_transducer(frame)
            self.angle_grad = cmd.angle_grad % GRAD_PER_TURN
            if not cmd.transmit:
                return b""
            ranges = sample_ranges_m(cmd.sample_period_ticks, cmd.number_of_samples, self.sound_speed_m_s)
            return encode_device_data(self.angle_grad, self.echo(self.angle_grad, ranges), mode=cmd.mode,
                                      gain_setting=cmd.gain_setting, transmit_duration_us=cmd.transmit_duration_us,
                                      sample_period_ticks=cmd.sample_period_ticks,
                                      transmit_frequency_khz=cmd.transmit_frequency_khz, src_id=self.device_id,
                                      dst_id=frame.src_id)
        if frame.message_id in (MOTOR_OFF, RESET):
            return encode_frame(ACK, frame.message_id.to_bytes(2, "little"), self.device_id, frame.src_id)
        text = b"not emulated\x00"
        return encode_frame(NACK, frame.message_id.to_bytes(2, "little") + text, self.device_id, frame.src_id)
