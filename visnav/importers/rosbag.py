"""ROS 1 and ROS 2 bags into the streams of a dive (opened with `rosbags`: ros_bag_file.py).

Each stream takes one topic, found by message type (the one with the most messages where several have the
type, said in the notes; `topics` overrides it, e.g. {"depth": "/bar30/pressure"}):
- sensor_msgs/Imu -> nav/imu.csv: linear_acceleration (specific force, m/s^2) and angular_velocity (rad/s).
  ROS's body frame is FLU (REP 103: x forward, y left, z up), the dive's FRD: x kept, y and z negated (a
  frame_id ending in ``_frd`` or ``_ned`` is taken as FRD already). A level IMU at rest reads az = +9.81 m/s^2
  in ROS, -9.81 here. Its orientation, when given (orientation_covariance[0] != -1; body FLU in world ENU),
  becomes nav/attitude.csv (body FRD in NED).
- sensor_msgs/FluidPressure (absolute, Pa) -> nav/depth.csv at the water density given.
- sensor_msgs/NavSatFix with status >= 0 -> GGA sentences (quality 1; 2 with SBAS or GBAS) in nav/gps.nmea.
- sensor_msgs/MagneticField (T) -> nav/mag.csv in µT, FLU to FRD as the IMU.
- The DVL: a std_msgs/String topic named ``*dvl*`` carrying the A50's JSON reports (the Water Linked driver's
  /dvl/json_data) is preferred: its reports go to nav/dvl.jsonl as received, plus host_time_s (the bag's
  receive time). Else the driver's DVL message (``*/msg/DVL``: time, velocity, fom, altitude, beams,
  velocity_valid, status) becomes A50 velocity reports at its header stamp.
- Two sensor_msgs/Image or CompressedImage topics become stereo pairs (ros_images.py): `left_topic` and
  `right_topic`, else the topics whose names differ only by "left" and "right"; the CameraInfo topics beside
  them become calibration.yaml.
Times are header stamps (Unix), the bag's receive time for a message without a stamp that is a Unix time.
"""
from __future__ import annotations

import json
import logging
import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stereo_rig.core.config import ConfigError
from stereo_rig.dive.depth import MIN_PRESSURE_PA, pressure_to_depth_m
from stereo_rig.dive.dvl import Beam, velocity_message
from stereo_rig.dive.gps import gga_sentence
from visnav.importers import PAIR_TOLERANCE_S
from visnav.importers.dive_writer import ImportedStreams, LogImportError, Series
from visnav.importers.ros_bag_file import deserialize, open_bag, stamp_ns
from visnav.importers.ros_images import CAMERA_INFO, IMAGE_TYPES, BagPairs, match_stamps, stereo_calibration

NAV_TYPES = {"imu": "sensor_msgs/msg/Imu", "depth": "sensor_msgs/msg/FluidPressure",
             "gps": "sensor_msgs/msg/NavSatFix", "mag": "sensor_msgs/msg/MagneticField"}
STREAMS = (*NAV_TYPES, "dvl")
DVL_JSON, DVL_MESSAGE = "std_msgs/msg/String", "/msg/DVL"
FLU_TO_FRD = np.array([1.0, -1.0, -1.0])
R_NED_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
GGA_QUALITY = {0: 1, 1: 2, 2: 2}          # NavSatStatus FIX, SBAS_FIX, GBAS_FIX -> GGA fix quality
DVL_CLOCK_TOLERANCE_S = 1.0
log = logging.getLogger(__name__)
SOURCE = "ROS header stamps (the recording computer's clock); the bag's receive time for messages without one"


def _readable(stream: str, msgtype: str) -> bool:
    if stream == "dvl":
        return msgtype.endswith(DVL_MESSAGE) or msgtype == DVL_JSON
    return msgtype == NAV_TYPES[stream]


def _found(stream: str, topic: str, msgtype: str) -> bool:
    """Found without being named: a String topic feeds the DVL only when its name says dvl."""
    return _readable(stream, msgtype) and (msgtype != DVL_JSON or "dvl" in topic.lower())


def _choose(stream: str, topics: dict, override: str | None) -> tuple[str | None, list[str]]:
    """The topic of `stream` (None without one) and the other topics it could have taken."""
    if override is not None:
        if override not in topics:
            raise ConfigError(f"--topic {stream}={override}: the bag has no such topic (topics: {', '.join(topics)})")
        msgtype = topics[override].msgtype
        if not _readable(stream, msgtype):
            raise ConfigError(f"--topic {stream}={override}: carries {msgtype}, which the {stream} stream does not "
                              "read (docs/importers.md)")
        return override, []
    found = sorted((t for t, i in topics.items() if _found(stream, t, i.msgtype)),
                   key=lambda t: (topics[t].msgtype != DVL_JSON, -topics[t].msgcount, t))
    return (found[0] if found else None), found[1:]


def _camera_topics(topics: dict, left: str | None, right: str | None) -> tuple[tuple[str, str] | None, list]:
    """The (left, right) image topics (None without a pair) and the other pairs it could have taken."""
    images = [t for t, i in topics.items() if i.msgtype in IMAGE_TYPES]
    if left or right:
        if not (left and right) or left == right:
            raise ConfigError(f"--left-topic {left} --right-topic {right}: two different image topics go together")
        for flag, topic in (("left", left), ("right", right)):
            if topic not in images:
                raise ConfigError(f"--{flag}-topic {topic}: not an image topic of the bag (image topics: "
                                  f"{', '.join(images) or 'none'})")
        return (left, right), []
    lower = {t.lower(): t for t in images}
    pairs = [(t, lower[t.lower().replace("left", "right")]) for t in images
             if "left" in t.lower() and t.lower().replace("left", "right") in lower]
    pairs.sort(key=lambda p: ("raw" not in p[0], topics[p[0]].msgtype != IMAGE_TYPES[0], -topics[p[0]].msgcount, p))
    return (pairs[0] if pairs else None), pairs[1:]


def _camera_info(topics: dict, image_topic: str) -> str | None:
    """The CameraInfo topic beside an image topic (/cam/left/camera_info for /cam/left/image_raw[/compressed])."""
    parts = image_topic.split("/")
    for k in range(len(parts) - 1, 0, -1):
        candidate = "/".join(parts[:k]) + "/camera_info"
        if candidate in topics and topics[candidate].msgtype == CAMERA_INFO:
            return candidate
    return None


@dataclass
class _Plan:
    """Topic -> what it feeds ("imu", ..., "dvl", "left", "right", "left_info", "right_info"), and the notes."""
    role: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)


def _plan(path: Path, topics: dict, overrides: dict, left: str | None, right: str | None) -> _Plan:
    plan = _Plan()
    for stream in STREAMS:
        topic, others = _choose(stream, topics, overrides.get(stream))
        if topic is not None:
            plan.role[topic] = stream
            plan.notes.append(f"{stream}: {topic}" + (f" (also {', '.join(others)}: --topic {stream}=TOPIC to take "
                                                      "another)" if others else ""))
    cameras, others = _camera_topics(topics, left, right)
    if cameras:
        plan.notes.append(f"stereo: {cameras[0]} and {cameras[1]}" + (
            f" (also {'; '.join(' and '.join(p) for p in others)}: --left-topic, --right-topic to take another)"
            if others else ""))
        for side, topic in zip(("left", "right"), cameras):
            plan.role[topic] = side
            info = _camera_info(topics, topic)
            if info is not None:
                plan.role[info] = f"{side}_info"
    if not set(plan.role.values()) - {"left_info", "right_info"}:
        raise LogImportError(f"{path}: no topic a dive stream reads (sensor_msgs Imu, FluidPressure, NavSatFix, "
                             "MagneticField, two Image/CompressedImage cameras, the Water Linked DVL message or its "
                             "JSON on a String topic named *dvl*); the bag has: " +
                             ", ".join(f"{t} ({i.msgtype}, {i.msgcount})" for t, i in topics.items()))
    return plan


def _vector(v) -> np.ndarray:
    return np.array([v.x, v.y, v.z], float)


def _is_frd(msg) -> bool:
    return msg.header.frame_id.endswith(("_frd", "_ned"))


class _Collector:
    """The messages of one pass over the bag, into `s` (nav streams) and the image stamps and camera infos."""

    def __init__(self, s: ImportedStreams, plan: _Plan):
        self.s, self.plan = s, plan
        self.stamps = {"left": [], "right": []}
        self.infos, self.frames, self.receive_timed = {}, Counter(), Counter()
        self.orientation = Series()              # qx qy qz qw, as in the message
        self.orientation_frd = None

    def add(self, topic: str, receive_ns: int, msg) -> None:
        role = self.plan.role[topic]
        t_ns, stamped = stamp_ns(msg, receive_ns)
        if not stamped and hasattr(msg, "header"):
            self.receive_timed[topic] += 1
        t = t_ns * 1e-9
        if role in ("left", "right"):
            self.stamps[role].append(t_ns)
        elif role.endswith("_info"):
            self.infos.setdefault(role, msg)
        elif role == "dvl":
            self._dvl(msg, t, receive_ns * 1e-9)
        else:
            getattr(self, "_" + role)(msg, t)

    def _imu(self, msg, t: float) -> None:
        frd = _is_frd(msg)
        self.frames[("imu", msg.header.frame_id, frd)] += 1
        sign = 1.0 if frd else FLU_TO_FRD
        self.s.imu.add(t, *(sign * _vector(msg.linear_acceleration)), *(sign * _vector(msg.angular_velocity)))
        q = msg.orientation
        if msg.orientation_covariance[0] != -1.0 and abs(math.hypot(q.x, q.y, q.z, q.w) - 1.0) < 0.01:
            self.orientation.add(t, q.x, q.y, q.z, q.w)
            self.orientation_frd = frd

    def _depth(self, msg, t: float) -> None:
        if not msg.fluid_pressure >= MIN_PRESSURE_PA:
            self.s.skip("depth_implausible_pressure")     # hPa or kPa instead of Pa, or a gauge pressure
            return
        self.s.depth.add(t, pressure_to_depth_m(msg.fluid_pressure, self.s.water_density_kg_m3))

    def _gps(self, msg, t: float) -> None:
        if msg.status.status < 0 or not (math.isfinite(msg.latitude) and math.isfinite(msg.longitude)):
            self.s.skip("gps_no_fix")
            return
        self.s.gps.append((t, gga_sentence(t, msg.latitude, msg.longitude, msg.altitude,
                                           GGA_QUALITY.get(int(msg.status.status), 1), satellites=0)))
        if self.s.origin_lat_lon is None:
            self.s.origin_lat_lon = (float(msg.latitude), float(msg.longitude))

    def _mag(self, msg, t: float) -> None:
        frd = _is_frd(msg)
        self.frames[("mag", msg.header.frame_id, frd)] += 1
        self.s.mag.add(t, *((1.0 if frd else FLU_TO_FRD) * _vector(msg.magnetic_field) * 1e6))

    def _dvl(self, msg, t: float, receive_s: float) -> None:
        if hasattr(msg, "data"):                                    # the A50's JSON, as received
            try:
                report = json.loads(msg.data)
            except ValueError:
                report = None
            if not isinstance(report, dict):
                self.s.skip("dvl_bad_json")
                return
            self.s.dvl.append({**report, "host_time_s": receive_s})
            return
        self.s.dvl.append(_dvl_report(msg, t))

    def attitude(self) -> Series:
        """The IMU's orientation as roll, pitch, yaw (deg) of the body FRD in NED."""
        out = Series()
        if not len(self.orientation):
            return out
        from scipy.spatial.transform import Rotation

        t, q = self.orientation.arrays()
        R = Rotation.from_quat(q).as_matrix()
        if not self.orientation_frd:
            R = R_NED_ENU @ R @ np.diag(FLU_TO_FRD)
        for ti, (yaw, pitch, roll) in zip(t, Rotation.from_matrix(R).as_euler("ZYX", degrees=True)):
            out.add(ti, roll, pitch, yaw)
        return out


def _dvl_report(msg, t: float) -> dict:
    """The Water Linked driver's DVL message as an A50 velocity report with host_time_s its stamp (it has no time
    of validity); covariance only where the message has one (the ROS 2 driver's)."""
    beams = tuple(Beam(int(b.id), float(b.velocity), float(b.distance), float(b.rssi), float(b.nsd), bool(b.valid))
                  for b in msg.beams)
    covariance = np.asarray(getattr(msg, "covariance", ()), float)
    altitude = float(msg.altitude) if msg.altitude >= 0 else math.nan
    m = velocity_message(t, _vector(msg.velocity), bool(msg.velocity_valid), altitude, float(msg.fom),
                         covariance.reshape(3, 3) if covariance.size == 9 else None, beams,
                         since_last_s=float(msg.time) * 1e-3, status=int(msg.status))
    for key in ("time_of_validity", "time_of_transmission") + (() if covariance.size == 9 else ("covariance",)):
        m.pop(key)
    return {**m, "host_time_s": t}


def _overrides(topics) -> dict:
    """{stream: topic} of a mapping or (stream, topic) pairs; ConfigError naming an unknown stream."""
    out = dict(topics or {})
    for stream, topic in out.items():
        if stream not in STREAMS:
            raise ConfigError(f"--topic {stream}={topic}: unknown stream {stream!r} (known: {', '.join(STREAMS)})")
    return out


def _notes(c: _Collector, s: ImportedStreams) -> None:
    for (stream, frame, frd), n in sorted(c.frames.items()):
        s.notes.append(f"{stream}: {n} messages in frame {frame!r}, " +
                       ("taken as FRD" if frd else "FLU (REP 103) turned into FRD: y and z negated"))
    s.notes += [f"{topic}: {n} messages without a Unix header stamp, at the bag's receive time"
                for topic, n in sorted(c.receive_timed.items())]
    if len(s.mag):
        s.notes.append("mag: microtesla")
    if len(s.gps):
        s.notes.append("gps: NavSatFix altitude (above the WGS84 ellipsoid) written as GGA's altitude; HDOP 1, "
                       "satellites 0 (not in the message)")
    note = _dvl_clock_note(s.dvl)
    if note:
        log.warning(note)
        s.notes.append(note)


def _dvl_clock_note(reports: list[dict]) -> str | None:
    """A note when the A50's own clock (time_of_validity) is off the bag's receive time by over a second."""
    offsets = [m["host_time_s"] - m["time_of_validity"] * 1e-6 for m in reports
               if isinstance(m.get("time_of_validity"), (int, float)) and m["time_of_validity"] > 0]
    offset = float(np.median(offsets)) if offsets else 0.0
    if abs(offset) <= DVL_CLOCK_TOLERANCE_S:
        return None
    return (f"dvl: the A50's clock (time_of_validity) is {abs(offset):.1f} s {'behind' if offset > 0 else 'ahead of'} "
            "the bag's receive time "
            "(its clock was not set); the reports are kept as received, and a dive reader takes time_of_validity "
            "first")


def _pairs(path: Path, c: _Collector, plan: _Plan, tolerance_s: float, s: ImportedStreams) -> BagPairs | None:
    """The matched stereo pairs, with the unmatched images counted and the stamp offsets noted."""
    sides = {role: topic for topic, role in plan.role.items() if role in ("left", "right")}
    if not sides:
        return None
    left, right = c.stamps["left"], c.stamps["right"]
    matches = match_stamps(left, right, round(tolerance_s * 1e9))
    for side, stamps in (("left", left), ("right", right)):
        for _ in range(len(stamps) - len(matches)):
            s.skip(f"{side}_image_unpaired")
    offsets = [abs(left[i] - right[j]) * 1e-9 for i, j in matches]
    s.notes.append(f"stereo: {len(matches)} pairs of {len(left)} left and {len(right)} right images within "
                   f"{tolerance_s:g} s" + (f" (largest offset {max(offsets):.6f} s)" if offsets else "") +
                   "; exposure unknown (0 in frames.csv); the camera mount is not in the bag: set [sensors.stereo]")
    return BagPairs(path, sides["left"], sides["right"], [(left[i], right[j]) for i, j in matches]) if matches \
        else None


def read_rosbag(path: str | Path, water_density_kg_m3: float, left_topic: str | None = None,
                right_topic: str | None = None, topics=None,
                pair_tolerance_s: float = PAIR_TOLERANCE_S) -> ImportedStreams:
    """The streams of a ROS 1 or ROS 2 bag (see the module text). `topics`: {stream: topic} (or pairs)
    overriding the choice for imu, depth, gps, mag, dvl; `pair_tolerance_s`: the largest stamp offset of a stereo
    pair (s)."""
    path = Path(path)
    overrides = _overrides(topics)
    s = ImportedStreams(path, "rosbag", SOURCE, water_density_kg_m3)
    with open_bag(path) as reader:
        plan = _plan(path, reader.topics, overrides, left_topic, right_topic)
        c = _Collector(s, plan)
        connections = [x for x in reader.connections if x.topic in plan.role]
        for connection, receive_ns, raw in reader.messages(connections=connections):
            c.add(connection.topic, receive_ns, deserialize(reader, raw, connection))
    s.notes += plan.notes
    s.attitude = c.attitude()
    s.pairs = _pairs(path, c, plan, pair_tolerance_s, s)
    if {"left_info", "right_info"} <= set(c.infos):
        s.calibration, note = stereo_calibration(c.infos["left_info"], c.infos["right_info"], str(path))
        s.notes.append(note)
    _notes(c, s)
    if not (len(s.imu) or len(s.depth) or len(s.mag) or s.gps or s.dvl or s.pairs):
        raise LogImportError(f"{path}: no sample to import: " + "; ".join(
            s.notes + [f"skipped: {k} {n}" for k, n in s.skipped.items()]))
    return s
