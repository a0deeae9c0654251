"""Synchronised pairs from two videos with a known offset, written into a dive's stereo folder.

Left frame i was captured at start + i / fps; the right video shows that moment at fractional index
j = i - offset_frames. `nearest` takes right frame round(j) and records its own capture time;
`interpolate` warps the two right frames around j to the left's time along their dense optical flow
(Farneback), so both images of a pair carry the left's time.
"""
from __future__ import annotations

import math

import cv2
import numpy as np

from stereo_rig.dive.pairs import PairWriter
from stereo_rig.sync import SyncError


class _SequentialVideo:
    """Frames of a video by non-decreasing index, read once, the last two kept."""

    def __init__(self, path: str):
        self.path, self.cap = path, cv2.VideoCapture(str(path))
        if not self.cap.isOpened():
            raise SyncError(f"{path}: OpenCV cannot open this video")
        self.next_index, self.kept = 0, {}

    def get(self, index: int) -> np.ndarray | None:
        """Frame `index`, or None past the end."""
        while self.next_index <= index:
            ok, img = self.cap.read()
            if not ok:
                return None
            self.kept = {k: v for k, v in self.kept.items() if k >= self.next_index - 1}
            self.kept[self.next_index] = img
            self.next_index += 1
        return self.kept.get(index)

    def close(self) -> None:
        self.cap.release()


def interpolate_frame(a: np.ndarray, b: np.ndarray, frac: float) -> np.ndarray:
    """The image `frac` of the way from `a` to `b` (0..1), warped along their dense optical flow."""
    if frac <= 1e-3 or frac >= 1 - 1e-3:
        return a.copy() if frac < 0.5 else b.copy()
    ga, gb = (cv2.cvtColor(x, cv2.COLOR_BGR2GRAY) if x.ndim == 3 else x for x in (a, b))
    flow_ab = cv2.calcOpticalFlowFarneback(ga, gb, None, 0.5, 4, 21, 3, 5, 1.1, 0)
    flow_ba = cv2.calcOpticalFlowFarneback(gb, ga, None, 0.5, 4, 21, 3, 5, 1.1, 0)
    h, w = ga.shape
    grid = np.dstack(np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32)))
    from_a = cv2.remap(a, *np.moveaxis(grid - frac * flow_ab, -1, 0), cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    from_b = cv2.remap(b, *np.moveaxis(grid - (1 - frac) * flow_ba, -1, 0), cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_REPLICATE)
    return cv2.addWeighted(from_a, 1 - frac, from_b, frac, 0)


def extract_pairs(left_path, right_path, offset_s: float, stereo_dir, rate_hz: float, mode: str = "interpolate",
                  start_time_s: float = 0.0, fps: float | None = None, exposure_s: float = 0.0) -> int:
    """Write pairs at `rate_hz` from the two videos into `stereo_dir` (dive format); returns how many.
    `exposure_s` goes to frames.csv (0: unknown, as videos rarely record it)."""
    if mode not in ("nearest", "interpolate"):
        raise SyncError(f"mode must be nearest or interpolate, got {mode!r}")
    left, right = _SequentialVideo(left_path), _SequentialVideo(right_path)
    fps = fps or left.cap.get(cv2.CAP_PROP_FPS)
    if not fps or not rate_hz > 0 or rate_hz > fps:
        raise SyncError(f"{left_path}: need a frame rate and 0 < rate_hz <= fps (got fps {fps}, rate {rate_hz})")
    writer, written, k = PairWriter(stereo_dir), 0, 0
    try:
        while True:
            i = int(round(k * fps / rate_hz))
            k += 1
            j = i - offset_s * fps
            if j < 0:
                continue
            img_l, j0 = left.get(i), int(math.floor(j))
            a, b = right.get(j0), right.get(j0 + 1)
            if img_l is None or a is None or (b is None and mode == "interpolate"):
                return written
            t_left = start_time_s + i / fps
            if mode == "nearest":
                jn = j0 + 1 if (j - j0 >= 0.5 and b is not None) else j0
                img_r, t_right = (b if jn > j0 else a), start_time_s + jn / fps + offset_s
            else:
                img_r, t_right = interpolate_frame(a, b, j - j0), t_left
            writer.write(img_l, img_r, t_left, t_right, exposure_s)
            written += 1
    finally:
        writer.close()
        left.close()
        right.close()
