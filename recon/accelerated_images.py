"""Image stages of the accelerated dense stereo on torch: rectification, grey, pyramids, window statistics.

Batches are (B, H, W) grey or (B, H, W, 3) BGR tensors on one device, pixel (x, y) at [b, y, x]. Each stage
reproduces its OpenCV counterpart on the CPU path: grey levels, pyramid levels and window statistics bit for
bit for uint8 images (sums of integers are exact in float32, the rest is IEEE float64 in the same order);
rectification within one grey level on about 1e-4 of the pixels (kornia samples in floating point, OpenCV
in fixed point). The window sums use pooling, not convolution, whose algorithm and TF32 use the backend
picks; the pyramid's convolution sums integers for uint8 levels and is rounded, so both stay exact on CUDA.
"""
from __future__ import annotations

from dataclasses import dataclass

import kornia
import numpy as np
import torch
import torch.nn.functional as F

from recon.correlation import WindowStats

_BINOMIAL = torch.tensor([1.0, 4.0, 6.0, 4.0, 1.0])


def as_batch(images, device: torch.device, dtype: torch.dtype | None = None) -> torch.Tensor:
    """A stack of equally sized images (array, tensor or sequence of them) as one tensor on `device`."""
    if isinstance(images, torch.Tensor):
        t = images
    elif isinstance(images, np.ndarray):
        t = torch.from_numpy(np.ascontiguousarray(images))
    else:
        t = torch.stack([torch.as_tensor(np.ascontiguousarray(a)) if isinstance(a, np.ndarray) else a for a in images])
    return t.to(device=device, dtype=dtype or t.dtype)


def rectify_batch(lefts, rights, maps, device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """Rectified (left, right) uint8 batches (B, H, W[, 3]) on `device`, as cv2.remap(INTER_LINEAR) gives.

    maps: (map1x, map1y, map2x, map2y) float32 H x W source pixel coordinates, the output of
    StereoCalibration.rectify_maps(); every pair of the batch shares them. Pixels whose source is
    outside the image are 0 (OpenCV's constant border).
    """
    out = []
    for images, mx, my in ((lefts, maps[0], maps[1]), (rights, maps[2], maps[3])):
        t = as_batch(images, device, torch.float32)
        grey = t.ndim == 3
        t = t[:, None] if grey else t.permute(0, 3, 1, 2)
        mx, my = (as_batch(m, device, torch.float32)[None].expand(t.shape[0], -1, -1) for m in (mx, my))
        r = kornia.geometry.transform.remap(t, mx, my, mode="bilinear", padding_mode="zeros", align_corners=True)
        r = torch.round(r).clamp_(0, 255).to(torch.uint8)
        out.append(r[:, 0] if grey else r.permute(0, 2, 3, 1).contiguous())
    return out[0], out[1]


def grey_batch(images: torch.Tensor) -> torch.Tensor:
    """(B, H, W) uint8 grey of a (B, H, W, 3) BGR uint8 batch, cv2.COLOR_BGR2GRAY's fixed-point rule
    (weights 0.114, 0.587, 0.299 in 15 bits, rounded); a grey batch is returned as it is."""
    if images.ndim == 3:
        return images
    c = images.to(torch.int32)
    return ((c[..., 0] * 3735 + c[..., 1] * 19235 + c[..., 2] * 9798 + 16384) >> 15).to(torch.uint8)


def pyramid_batch(images: torch.Tensor, levels: int) -> list[torch.Tensor]:
    """[level 0 = images, ..., level `levels`] of a (B, H, W) batch, each level cv2.pyrDown of the one before.

    5 x 5 binomial blur with a reflect-101 border, then every second pixel from (0, 0): level k has
    ceil(H / 2^k) rows, and its pixel (x, y) is the blurred pixel (2^k x, 2^k y) of level 0. uint8 levels
    are rounded half up as OpenCV does; float levels are not rounded.
    """
    kernel = (_BINOMIAL[:, None] * _BINOMIAL[None, :]).to(images.device)[None]   # integer weights, sum 256
    out = [images]
    for _ in range(levels):
        x = out[-1]
        s = kornia.filters.filter2d(x[:, None].to(torch.float32), kernel, border_type="reflect")[:, 0, ::2, ::2]
        if x.dtype == torch.uint8:      # s is an integer; rounding it first undoes any convolution algorithm's error
            out.append(torch.floor((torch.round(s) + 128) / 256).to(torch.uint8))
        else:
            out.append((s / 256).to(x.dtype))
    return out


def _reflect_index(n: int, r: int, device: torch.device) -> torch.Tensor:
    """Indices of a length-n axis padded by r on both sides with OpenCV's BORDER_REFLECT (edge repeated)."""
    i = torch.arange(-r, n + r, device=device)
    return torch.where(i < 0, -1 - i, torch.where(i >= n, 2 * n - 1 - i, i))


@dataclass(frozen=True)
class TorchStats:
    """Window statistics of a batch, as recon.correlation.WindowStats per image: (B, H, W) float32 tensors
    of the grey levels, the (2 radius + 1)^2 window mean and the zero-mean norm sqrt(sum (a - mean)^2)."""
    image: torch.Tensor
    mean: torch.Tensor
    norm: torch.Tensor
    radius: int

    def numpy(self, b: int) -> WindowStats:
        """Image b of the batch as the CPU path's WindowStats (numpy, C-contiguous)."""
        get = lambda t: np.ascontiguousarray(t[b].cpu().numpy())
        return WindowStats(get(self.image), get(self.mean), get(self.norm), self.radius)


def window_stats(images, radius: int, device: torch.device) -> TorchStats:
    """Window mean and norm of a (B, H, W) batch of grey images (grey levels), WindowStats.of's rule:
    box filters with a BORDER_REFLECT border, var = max(mean(a^2) - mean(a)^2, 0) * n, n = (2 radius + 1)^2."""
    img = as_batch(images, device, torch.float32)
    _, h, w = img.shape
    k, n = 2 * radius + 1, (2 * radius + 1) ** 2
    padded = img[:, _reflect_index(h, radius, img.device)][:, :, _reflect_index(w, radius, img.device)][:, None]

    def window_mean(t: torch.Tensor) -> torch.Tensor:      # exact box sum (float32), scaled in float64
        s = F.avg_pool2d(F.avg_pool2d(t, (1, k), 1, divisor_override=1), (k, 1), 1, divisor_override=1)
        return (s[:, 0].double() * (1.0 / n)).float()

    mean, sq = window_mean(padded), window_mean(padded * padded)
    var = torch.clamp(sq - mean * mean, min=0.0) * n
    return TorchStats(img, mean, torch.sqrt(var.double()).float(), radius)   # float64 sqrt: correctly rounded
