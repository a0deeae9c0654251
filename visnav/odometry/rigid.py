"""Closed-form rigid motion between matched point sets (Arun, Huang & Blostein 1987) and RANSAC.

`arun` solves min sum w_i |R a_i + t - b_i|^2 over rotations R and translations t in
2D or 3D by the SVD of the weighted cross-covariance; the determinant check turns
a reflection into the nearest proper rotation (Umeyama's correction), so the
result is always a rotation even for nearly planar or noisy sets. It works on
stacks of problems at once, which is how RANSAC scores all its hypotheses together.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from stereo_rig.core.errors import VisnavError


BATCH = 50                 # RANSAC hypotheses scored together
CONFIDENCE = 0.999         # RANSAC stops when an all-inlier sample was drawn with this probability


class RigidError(VisnavError):
    """Point sets that cannot define a rigid motion (too few, mismatched shapes)."""


def arun(a: np.ndarray, b: np.ndarray, weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) with b ~ R @ a + t for point sets of shape (..., N, d), d = 2 or 3, N >= d.
    R has shape (..., d, d) and t (..., d)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.shape != b.shape or a.ndim < 2 or a.shape[-1] not in (2, 3) or a.shape[-2] < a.shape[-1]:
        raise RigidError(f"need two N x 2 or N x 3 point sets with N >= d, got {a.shape} and {b.shape}")
    w = np.ones(a.shape[-2]) if weights is None else np.asarray(weights, np.float64)
    w = w / w.sum(axis=-1, keepdims=True)
    ca, cb = np.einsum("...n,...nd->...d", w, a), np.einsum("...n,...nd->...d", w, b)
    H = np.einsum("...nd,...ne->...de", a - ca[..., None, :], (b - cb[..., None, :]) * w[..., None])
    U, _, Vt = np.linalg.svd(H)
    V, Ut = np.swapaxes(Vt, -1, -2), np.swapaxes(U, -1, -2)
    sign = np.sign(np.linalg.det(V @ Ut))
    V[..., :, -1] *= np.where(sign == 0, 1.0, sign)[..., None]
    R = V @ Ut
    return R, cb - np.einsum("...de,...e->...d", R, ca)


def ransac_rigid(a: np.ndarray, b: np.ndarray, residual: Callable[[np.ndarray, np.ndarray], np.ndarray],
                 threshold: float, iterations: int = 200, rng: np.random.Generator | None = None,
                 sample_mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RANSAC over minimal Arun solutions (at most `iterations`, fewer once the inlier ratio found makes
    more pointless): (R, t, inlier mask) maximising the number of matches with residual < threshold, then
    re-solved on its inliers among the sample pool while that loses none. `residual(R, t)` takes stacks
    R (K, d, d), t (K, d) and gives (K, N) values. `sample_mask`: the matches minimal samples are drawn from (for
    example only points near enough for a well-conditioned 3D position); all matches are scored."""
    n, d = a.shape
    pool = np.flatnonzero(sample_mask) if sample_mask is not None else np.arange(n)
    if len(pool) < d + 1:
        raise RigidError(f"RANSAC needs at least {d + 1} usable matches, got {len(pool)}")
    rng = rng or np.random.default_rng(0)
    best, R, t, done, needed = np.zeros(n, bool), None, None, 0, iterations
    while done < min(needed, iterations):        # batches of hypotheses until enough for 99.9 % confidence
        pick = rng.integers(0, len(pool), (BATCH, d))
        pick = pool[pick[np.all(np.diff(np.sort(pick, axis=1), axis=1) > 0, axis=1)]]
        Rk, tk = arun(a[pick], b[pick])
        inliers = residual(Rk, tk) < threshold
        k = int(np.argmax(inliers.sum(axis=1)))
        if inliers[k].sum() > best.sum():
            R, t, best = Rk[k], tk[k], inliers[k]
            w = best.sum() / n
            needed = int(np.ceil(np.log(1 - CONFIDENCE) / np.log(max(1e-12, 1 - w ** d)))) if w < 1 else 1
        done += BATCH
    if best.sum() < d + 1:
        raise RigidError(f"RANSAC found no consistent minimal sample ({int(best.sum())} inliers at best)")
    in_pool = np.zeros(n, bool)
    in_pool[pool] = True
    for _ in range(2):    # re-solve on the inliers of the pool while that keeps or adds inliers
        R2, t2 = arun(a[best & in_pool], b[best & in_pool]) if (best & in_pool).sum() >= d else (R, t)
        again = residual(R2[None], t2[None])[0] < threshold
        if again.sum() < best.sum():
            break
        R, t, best = R2, t2, again
    return R, t, best
