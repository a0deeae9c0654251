"""Aided velocity and position deltas to an ArduSub autopilot over MAVLink (pymavlink), as the BlueOS
Water Linked DVL extension feeds ArduSub's EKF3 (with ``VISO_TYPE`` = 1 and ``EK3_SRC1_VELXY`` = 6, ExtNav).

- VISION_SPEED_ESTIMATE: usec, x, y, z velocity (m/s) in the local NED frame, row-major 3x3 covariance
  ((m/s)^2; NaN in the first entry means unknown), reset_counter.
- VISION_POSITION_DELTA: time_usec, time_delta_usec, angle_delta (rad, roll/pitch/yaw change of the
  body frame since the previous message), position_delta (m, in the body FRD frame of the previous
  message), confidence 0-100 %. The BlueOS extension sends the DVL's velocity times its `time`
  interval here, with confidence 100 (1 - min(fom, 0.4) / 0.4); `confidence_from_fom` is that rule.

MAVLink 2 is used (the covariance and reset counter are MAVLink 2 extension fields). Times are
microseconds: of the Unix epoch by default, as pymavlink's clients expect.
"""
from __future__ import annotations

import math
import os
import time

import numpy as np

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink is imported: MAVLink 2 messages

SOURCE_COMPONENT = 197  # MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY
FOM_NO_CONFIDENCE_M_S = 0.4


def confidence_from_fom(fom_m_s: float) -> float:
    """Confidence in percent from a figure of merit (m/s), the BlueOS DVL extension's mapping."""
    if not math.isfinite(fom_m_s):
        return 0.0
    return 100.0 * (1.0 - min(FOM_NO_CONFIDENCE_M_S, max(fom_m_s, 0.0)) / FOM_NO_CONFIDENCE_M_S)


class MavlinkOut:
    """A MAVLink sender; `url` is a pymavlink connection string (``udpout:192.168.2.1:14550``,
    ``tcp:127.0.0.1:5760``, ``/dev/ttyACM0``)."""

    def __init__(self, url: str, source_system: int = 1, source_component: int = SOURCE_COMPONENT):
        from pymavlink import mavutil

        self._mavutil = mavutil
        self.conn = mavutil.mavlink_connection(url, source_system=source_system, source_component=source_component)
        self._reset_counter = 0

    def heartbeat(self) -> None:
        """A heartbeat as an onboard companion component (send about once a second)."""
        m = self._mavutil.mavlink
        self.conn.mav.heartbeat_send(m.MAV_TYPE_ONBOARD_CONTROLLER, m.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def reset(self) -> None:
        """Count a reset of the estimate (a jump the autopilot should not fuse across)."""
        self._reset_counter = (self._reset_counter + 1) % 256

    def speed_estimate(self, t_s: float, velocity_ned_m_s, covariance=None) -> None:
        """VISION_SPEED_ESTIMATE of a velocity in the local NED frame (m/s), covariance (3,3) (m/s)^2."""
        cov = [math.nan] + [0.0] * 8 if covariance is None else np.asarray(covariance, float).ravel().tolist()
        v = [float(x) for x in velocity_ned_m_s]
        self.conn.mav.vision_speed_estimate_send(int(t_s * 1e6), v[0], v[1], v[2], cov, self._reset_counter)

    def position_delta(self, t_s: float, dt_s: float, position_delta_body_m, angle_delta_rad=(0.0, 0.0, 0.0),
                       confidence_pct: float = 100.0) -> None:
        """VISION_POSITION_DELTA: motion over the last `dt_s` seconds in the previous body FRD frame."""
        self.conn.mav.vision_position_delta_send(int(t_s * 1e6), int(round(dt_s * 1e6)),
                                                 [float(a) for a in angle_delta_rad],
                                                 [float(p) for p in position_delta_body_m], float(confidence_pct))

    def close(self) -> None:
        self.conn.close()


class MavlinkListener:
    """Receives MAVLink messages on `url` (``udpin:127.0.0.1:14550``): the autopilot's side, for tests."""

    def __init__(self, url: str):
        from pymavlink import mavutil

        self.conn = mavutil.mavlink_connection(url)

    def receive(self, types: tuple[str, ...], count: int, timeout_s: float = 5.0) -> list:
        """The first `count` messages of `types` to arrive within `timeout_s`."""
        got, deadline = [], time.monotonic() + timeout_s
        while len(got) < count and time.monotonic() < deadline:
            msg = self.conn.recv_match(type=list(types), blocking=True, timeout=0.2)
            if msg is not None:
                got.append(msg)
        return got

    def close(self) -> None:
        self.conn.close()
