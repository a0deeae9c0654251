"""The stereo part of a ROS bag: two image topics paired by their stamps, decoded, and the calibration of two
`sensor_msgs/CameraInfo` topics.

Images (`sensor_msgs/Image` in the encodings of `ENCODINGS`, or `sensor_msgs/CompressedImage` that OpenCV
decodes: jpeg, png) become OpenCV arrays (colour as BGR, 8 or 16 bit as stored). A left and a right image
form a pair when each is the other's nearest in header stamp and they are at most `tolerance_s` apart;
the others are left out and counted. The pairs are read from the bag again while they are written, so a
long bag's images never sit in memory together.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from stereo_rig.calibration import StereoCalibration, check_calibration, q_from_projections
from visnav.importers.dive_writer import LogImportError
from visnav.importers.ros_bag_file import deserialize, open_bag, stamp_ns

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
# ROS encoding: (sample type, channels, OpenCV conversion to BGR or None); Bayer as cv_bridge maps it
ENCODINGS = {
    "mono8": (np.uint8, 1, None), "8UC1": (np.uint8, 1, None), "mono16": (np.uint16, 1, None),
    "16UC1": (np.uint16, 1, None), "bgr8": (np.uint8, 3, None), "8UC3": (np.uint8, 3, None),
    "rgb8": (np.uint8, 3, cv2.COLOR_RGB2BGR), "bgra8": (np.uint8, 4, None), "rgba8": (np.uint8, 4, cv2.COLOR_RGBA2BGRA),
    "bgr16": (np.uint16, 3, None), "rgb16": (np.uint16, 3, cv2.COLOR_RGB2BGR),
    "bayer_rggb8": (np.uint8, 1, cv2.COLOR_BayerBG2BGR), "bayer_bggr8": (np.uint8, 1, cv2.COLOR_BayerRG2BGR),
    "bayer_gbrg8": (np.uint8, 1, cv2.COLOR_BayerGR2BGR), "bayer_grbg8": (np.uint8, 1, cv2.COLOR_BayerGB2BGR),
    "yuv422": (np.uint8, 2, cv2.COLOR_YUV2BGR_UYVY),
}
OPENCV_DISTORTION = ("plumb_bob", "rational_polynomial", "")    # D in OpenCV's order (k1 k2 p1 p2 k3 ...)


def decode_image(msg, topic: str) -> np.ndarray:
    """An Image or CompressedImage message as an OpenCV array; LogImportError naming the topic if it cannot be."""
    data = np.frombuffer(msg.data, np.uint8)
    if hasattr(msg, "format"):
        image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
        if image is None:
            raise LogImportError(f"{topic}: a CompressedImage ({msg.format!r}) that OpenCV cannot decode")
        return image
    if msg.encoding not in ENCODINGS:
        raise LogImportError(f"{topic}: image encoding {msg.encoding!r} is not read (known: {', '.join(ENCODINGS)})")
    kind, channels, conversion = ENCODINGS[msg.encoding]
    sample = np.dtype(kind).newbyteorder(">" if msg.is_bigendian else "<")
    row_bytes = msg.width * channels * sample.itemsize
    if msg.step < row_bytes or data.size < msg.height * msg.step:
        raise LogImportError(f"{topic}: a {msg.width}x{msg.height} {msg.encoding} image with step {msg.step} "
                             f"and {data.size} bytes of data: cut or inconsistent")
    rows = data[: msg.height * msg.step].reshape(msg.height, msg.step)[:, :row_bytes]
    image = np.ascontiguousarray(rows).view(sample).astype(kind).reshape(msg.height, msg.width, channels)
    image = image[:, :, 0] if channels == 1 else image
    return cv2.cvtColor(image, conversion) if conversion is not None else image


def _nearest(sorted_t: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Index into `sorted_t` of the nearest value to each of `t`."""
    if len(sorted_t) == 1:
        return np.zeros(len(t), int)
    k = np.clip(np.searchsorted(sorted_t, t), 1, len(sorted_t) - 1)
    return np.where(t - sorted_t[k - 1] <= sorted_t[k] - t, k - 1, k)


def match_stamps(t_left, t_right, tolerance: float) -> list[tuple[int, int]]:
    """(i, j) of every left stamp i and right stamp j that are each other's nearest and within `tolerance` (same
    unit as the stamps), in the order of the left stamps."""
    tl, tr = np.asarray(t_left), np.asarray(t_right)
    if not len(tl) or not len(tr):
        return []
    ol, orr = np.argsort(tl, kind="stable"), np.argsort(tr, kind="stable")
    j = orr[_nearest(tr[orr], tl)]                 # nearest right of each left
    i = ol[_nearest(tl[ol], tr)]                   # nearest left of each right
    return [(a, int(j[a])) for a in ol if i[j[a]] == a and abs(tl[a] - tr[j[a]]) <= tolerance]


@dataclass
class BagPairs:
    """The stereo pairs of a bag: the two topics and the header stamps (ns) of each pair, in time order.
    Iterating reads the bag again and yields (left, right, t_left_s, t_right_s), pair by pair."""

    path: Path
    left_topic: str
    right_topic: str
    stamps_ns: list[tuple[int, int]]

    def __len__(self) -> int:
        return len(self.stamps_ns)

    @property
    def start_time_s(self) -> float:
        return min(min(p) for p in self.stamps_ns) * 1e-9

    def __iter__(self):
        wanted = [{t: k for k, t in enumerate(side)} for side in zip(*self.stamps_ns)]
        pending, next_k = {}, 0
        with open_bag(self.path) as reader:
            topics = (self.left_topic, self.right_topic)
            connections = [c for c in reader.connections if c.topic in topics]
            for c, receive_ns, raw in reader.messages(connections=connections):
                msg = deserialize(reader, raw, c)
                side = topics.index(c.topic)
                k = wanted[side].get(stamp_ns(msg, receive_ns)[0])
                if k is None or k < next_k:
                    continue
                pending.setdefault(k, [None, None])[side] = decode_image(msg, c.topic)
                while next_k in pending and all(x is not None for x in pending[next_k]):
                    left, right = pending.pop(next_k)
                    t_left, t_right = self.stamps_ns[next_k]
                    yield left, right, t_left * 1e-9, t_right * 1e-9
                    next_k += 1


def _field(msg, name: str) -> np.ndarray:
    """A CameraInfo array field: ROS 2 spells them d, k, r, p; ROS 1 D, K, R, P."""
    value = getattr(msg, name.lower()) if hasattr(msg, name.lower()) else getattr(msg, name)
    return np.asarray(value, float)


def _distortion(msg) -> np.ndarray:
    d = _field(msg, "D")
    return d if d.size else np.zeros(5)


def stereo_calibration(left, right, where: str) -> tuple[StereoCalibration | None, str]:
    """The rig of two CameraInfo messages (ROS's stereo calibration: K, D, the rectifying R and projection P of
    each camera) and a note. Extrinsics: X_right = R X_left + T with R = R2^T R1, T = R2^T [Tx/fx', Ty/fy', 0],
    Tx = P2[0,3] (metres). None, with the reason, for uncalibrated cameras, a distortion model OpenCV does not
    use, or no baseline."""
    size = (int(left.width), int(left.height))
    if size != (int(right.width), int(right.height)):
        return None, f"{where}: the two cameras' sizes differ ({size} and {right.width}x{right.height}): no calibration"
    for msg in (left, right):
        if msg.distortion_model not in OPENCV_DISTORTION:
            return None, f"{where}: distortion model {msg.distortion_model!r} is not OpenCV's: no calibration"
    K1, K2 = _field(left, "K").reshape(3, 3), _field(right, "K").reshape(3, 3)
    if not (K1[0, 0] > 0 and K2[0, 0] > 0):
        return None, f"{where}: the cameras are not calibrated (K is zero): no calibration"
    R1, R2 = _field(left, "R").reshape(3, 3), _field(right, "R").reshape(3, 3)
    P1, P2 = _field(left, "P").reshape(3, 4), _field(right, "P").reshape(3, 4)
    T = R2.T @ np.array([P2[0, 3] / P2[0, 0], P2[1, 3] / P2[1, 1], 0.0])
    calib = StereoCalibration(size, K1, _distortion(left), K2, _distortion(right), R2.T @ R1, T, R1, R2, P1, P2,
                              q_from_projections(P1, P2) if P2[0, 3] else None, source=where)
    try:
        check_calibration(calib, where)
    except ValueError as e:
        return None, f"{e}: no calibration"
    return calib, f"{where}: calibration from camera_info, baseline {calib.baseline:.4f} m"
