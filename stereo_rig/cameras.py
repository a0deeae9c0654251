"""Camera back-ends for capture: V4L2/USB through OpenCV, video files, and simulated cameras.

Every back-end has `open()`, `set_exposure(exposure_s, gain)`, `grab(trigger) -> Frame` and `close()`;
`grab` raises CameraError when the camera is gone (unplugged, end of file), and `open` may be called again
to bring it back. Frame times are host Unix seconds at the middle of the exposure.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable

import cv2
import numpy as np

from stereo_rig.core.errors import VisnavError
from stereo_rig.trigger import Trigger


class CameraError(VisnavError, OSError):
    """A camera that cannot be opened or stopped delivering frames; the message names it."""


@dataclass
class Frame:
    """One image with its capture time (host Unix s, mid-exposure), exposure (s) and gain (dB)."""

    image: np.ndarray
    t_s: float
    exposure_s: float
    gain_db: float
    transfer_s: float = 0.0


class OpenCVCamera:
    """A V4L2/USB camera through cv2.VideoCapture, automatic exposure, gain and white balance off.

    The frame time is the host time when the frame arrived minus `latency_s` (the camera's transfer time,
    measured once for the model), since V4L2 through OpenCV gives no sensor timestamp.
    """

    def __init__(self, device: int | str, name: str = "", latency_s: float = 0.0, size_wh=None):
        self.device, self.name = device, name or f"camera {device}"
        self.latency_s, self.size_wh = latency_s, size_wh
        self._cap = None
        self.exposure_s, self.gain_db = 0.01, 0.0

    def open(self) -> None:
        self.close()
        cap = cv2.VideoCapture(self.device, cv2.CAP_V4L2 if isinstance(self.device, int) else cv2.CAP_ANY)
        if not cap.isOpened():
            raise CameraError(f"{self.name}: cannot open {self.device!r}")
        if self.size_wh:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.size_wh[0])
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.size_wh[1])
        cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, 1)  # V4L2: 1 = manual, 3 = aperture priority
        cap.set(cv2.CAP_PROP_AUTO_WB, 0)
        cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        self._cap = cap
        self.set_exposure(self.exposure_s, self.gain_db)

    def set_exposure(self, exposure_s: float, gain_db: float) -> None:
        self.exposure_s, self.gain_db = exposure_s, gain_db
        if self._cap is not None:
            self._cap.set(cv2.CAP_PROP_EXPOSURE, exposure_s * 1e4)  # V4L2 exposure_absolute: 100 us units
            self._cap.set(cv2.CAP_PROP_GAIN, gain_db)

    def grab(self, trigger: Trigger) -> Frame:
        if self._cap is None:
            raise CameraError(f"{self.name}: not open")
        ok, image = self._cap.read()
        arrived = time.time()
        if not ok or image is None:
            raise CameraError(f"{self.name}: no frame (unplugged?)")
        return Frame(image, arrived - self.latency_s - self.exposure_s / 2, self.exposure_s, self.gain_db,
                     transfer_s=self.latency_s)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class VideoFileCamera:
    """Frames of a video file in order, timed `start_time_s + i / fps` (default start: now); exposure is
    whatever was recorded. `finite`: once it ends it does not come back."""

    finite = True

    def __init__(self, path: str, name: str = "", start_time_s: float | None = None):
        self.path, self.name = path, name or path
        self.start_time_s = time.time() if start_time_s is None else start_time_s
        self._cap, self._index, self.fps = None, 0, 0.0
        self.exposure_s, self.gain_db = 0.0, 0.0

    def open(self) -> None:
        if self._cap is not None:
            return
        cap = cv2.VideoCapture(self.path)
        if not cap.isOpened():
            raise CameraError(f"{self.path}: cannot open the video")
        self.fps = cap.get(cv2.CAP_PROP_FPS) or 30.0
        self._cap = cap

    def set_exposure(self, exposure_s: float, gain_db: float) -> None:
        self.exposure_s, self.gain_db = exposure_s, gain_db  # recorded video: nothing to set

    def grab(self, trigger: Trigger) -> Frame:
        if self._cap is None:
            raise CameraError(f"{self.name}: not open")
        ok, image = self._cap.read()
        if not ok:
            raise CameraError(f"{self.path}: no more frames after {self._index}")
        t_s = self.start_time_s + self._index / self.fps
        self._index += 1
        return Frame(image, t_s, self.exposure_s, self.gain_db)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class SimulatedCamera:
    """A camera whose images come from `render(t_s, exposure_s, gain_db) -> image` (the simulator's).

    It fires `delay_s` after the trigger and takes `transfer_s` to deliver; `unplugged` makes grabs fail
    (and `open` fail too while `plugged` is False), as a cable pulled out would.
    """

    def __init__(self, render: Callable[[float, float, float], np.ndarray], name: str = "sim",
                 delay_s: float = 0.0, transfer_s: float = 0.0):
        self.render, self.name = render, name
        self.delay_s, self.transfer_s = delay_s, transfer_s
        self.plugged, self._open = True, False
        self.exposure_s, self.gain_db = 0.01, 0.0

    def open(self) -> None:
        if not self.plugged:
            raise CameraError(f"{self.name}: not found")
        self._open = True

    def set_exposure(self, exposure_s: float, gain_db: float) -> None:
        self.exposure_s, self.gain_db = exposure_s, gain_db

    def grab(self, trigger: Trigger) -> Frame:
        if not (self.plugged and self._open):
            self._open = False
            raise CameraError(f"{self.name}: no frame (unplugged)")
        t_s = trigger.t_s + self.delay_s + self.exposure_s / 2
        image = self.render(t_s, self.exposure_s, self.gain_db)
        if self.transfer_s:
            time.sleep(self.transfer_s)
        return Frame(image, t_s, self.exposure_s, self.gain_db, transfer_s=self.transfer_s)

    def close(self) -> None:
        self._open = False
