"""Reading a stereo pair, with errors that name the file and the problem."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from stereo_rig.core.errors import VisnavError


class ImageError(VisnavError):
    """An image, or a pair of images, that the stereo pipeline cannot use."""


@dataclass(frozen=True)
class StereoPair:
    """A stereo pair as read from disk: grey uint8 images for matching, colour ones for clouds.

    The colour images are BGR uint8 (H x W x 3), or the grey images (H x W) for grey pairs.
    """
    left: np.ndarray
    right: np.ndarray
    left_colour: np.ndarray
    right_colour: np.ndarray
    left_path: Path
    right_path: Path

    @property
    def size(self) -> tuple[int, int]:
        """Image size (width, height) in pixels."""
        return self.left.shape[1], self.left.shape[0]

    def swapped(self) -> StereoPair:
        """The same pair with the two images' roles exchanged."""
        return StereoPair(self.right, self.left, self.right_colour, self.left_colour, self.right_path, self.left_path)


def read_image(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(grey, colour) uint8 versions of the image at `path`; colour is the grey image for a grey file.

    The grey image is OpenCV's own decoding to grey (as `cv2.imread(path, 0)`), 16-bit files are
    brought to 8 bits, an alpha channel is dropped.
    """
    path = Path(path)
    if not path.is_file():
        raise ImageError(f"{path}: no such image file")
    colour = cv2.imread(str(path), cv2.IMREAD_ANYCOLOR)
    if colour is None or colour.size == 0:
        raise ImageError(f"{path}: not a readable image (OpenCV cannot decode it)")
    grey = colour if colour.ndim == 2 else cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    return grey, colour


def read_pair(left_path: str | Path, right_path: str | Path) -> StereoPair:
    """The stereo pair at `left_path`, `right_path`; both must have the same size and be both grey or both colour."""
    (left, left_colour), (right, right_colour) = read_image(left_path), read_image(right_path)
    if left.shape != right.shape:
        raise ImageError(f"{right_path}: size {right.shape[1]}x{right.shape[0]} differs from the left image "
                         f"{left_path} ({left.shape[1]}x{left.shape[0]}); a stereo pair needs equal sizes")
    if left_colour.ndim != right_colour.ndim:
        kind = lambda img: "colour" if img.ndim == 3 else "grey"
        raise ImageError(f"{right_path} is {kind(right_colour)} but {left_path} is {kind(left_colour)}: "
                         "both images of a pair must come from cameras of the same kind")
    return StereoPair(left, right, left_colour, right_colour, Path(left_path), Path(right_path))
