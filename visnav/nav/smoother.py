"""Offline smoothing: the Rauch-Tung-Striebel backward pass over the error-state filter's forward pass.

The forward filter's covariance changes by transitions (propagation Phi, resets) and updates, whose corrections
dx are injected into the nominal state. Between two transitions j -> j+1 the RTS gain is
C_j = P_j Phi_j^T (P_{j+1}^-)^-1 (P_j the posterior at j, P_{j+1}^- the prior at j+1); an update is a
transition with gain identity. The smoothed error e_j (against the posterior nominal at j) then follows
    e_j = C_j (e_{j+1} + D_{j+1}),    P^s_j = P_j + C_j (P^s_{j+1} - P_{j+1}^-) C_j^T,
D_{j+1} the corrections injected at j+1 (the smoothed error against the prior nominal there is e + D).
Storing every transition (every 20 ms and at every update) would take megabytes per second, so the
recorder folds them, during the forward pass, into one affine map per interval between output samples
(nodes a -> b): e_a = G e_b + g and P^s_a = G P^s_b G^T + Q, with G = C_a ... C_{b-1},
g = sum_i (C_a ... C_{i-1}) D_i and Q = sum_i (C_a ... C_{i-1}) (P_i - C_i P_{i+1}^- C_i^T) (...)^T.
Only the nodes' nominal states and covariances and these maps are kept (a few kB per output sample); the
backward pass is then one affine step per sample. States with no variance at all (calibration states
switched off) are left out of the recursion: they stay as the filter has them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from visnav.nav.eskf import P, TH
from visnav.nav.strapdown import exp_so3


class RtsRecorder:
    """Attached to an ErrorStateKF (`kf.recorder`): folds its transitions and corrections into one affine map
    per interval between `node` calls (the output samples). `live`: the state indices smoothed."""

    def __init__(self, live: np.ndarray):
        self.live = np.asarray(live)
        n = len(self.live)
        self._I = np.eye(n)
        self._reset()
        self.nodes: list[tuple] = []       # (position, R_nb, P_live) of each node
        self.maps: list[tuple] = []        # (G, g, Q) from node k + 1 back to node k

    def _reset(self) -> None:
        n = len(self.live)
        self.M, self.g, self.Q, self.D = self._I.copy(), np.zeros(n), np.zeros((n, n)), np.zeros(n)
        self._started = False

    def transition(self, P_post: np.ndarray, Phi: np.ndarray, P_prior: np.ndarray) -> None:
        """The covariance went from P_post to P_prior through Phi (full N_STATES matrices)."""
        if not self.nodes:
            return
        ix = np.ix_(self.live, self.live)
        Pa, F, Pb = P_post[ix], Phi[ix], P_prior[ix]
        if self.D.any():
            self.g += self.M @ self.D
            self.D[:] = 0.0
        s = np.sqrt(np.diag(Pb))
        Ct = np.linalg.solve(Pb / np.outer(s, s), (F @ Pa) / s[:, None]) / s[:, None]   # C^T = Pb^-1 F Pa
        C = Ct.T
        self.Q += self.M @ (Pa - C @ F @ Pa) @ self.M.T
        self.M = self.M @ C

    def correction(self, dx: np.ndarray) -> None:
        """An update injected dx (N_STATES) into the nominal state."""
        if self.nodes:
            self.D += dx[self.live]

    def node(self, p_n: np.ndarray, R_nb: np.ndarray, P_full: np.ndarray) -> None:
        """An output sample: the nominal position and attitude now and the covariance (after the updates)."""
        if self.nodes:
            self.g += self.M @ self.D
            self.maps.append((self.M, self.g, 0.5 * (self.Q + self.Q.T)))
        self._reset()
        self.nodes.append((p_n.copy(), R_nb.copy(), P_full[np.ix_(self.live, self.live)].copy()))


@dataclass
class Smoothed:
    """The smoothed trajectory at the filter's output samples: positions (K,3) m NED, quaternions xyzw (K,4),
    one-sigmas of the error states (K, N_STATES; the filter's for states outside the recursion), position
    covariances (K,3,3)."""
    p_n: np.ndarray
    quat_xyzw: np.ndarray
    sigma: np.ndarray
    cov_p: np.ndarray


def smooth(recorder: RtsRecorder, filter_sigma: np.ndarray) -> Smoothed:
    """The backward pass over what `recorder` kept; `filter_sigma` (K, N_STATES) the forward one-sigmas."""
    live = recorder.live
    K = len(recorder.nodes)
    lp = [int(np.flatnonzero(live == i)[0]) for i in range(P.start, P.stop)]
    lt = [int(np.flatnonzero(live == i)[0]) for i in range(TH.start, TH.stop)]
    e = np.zeros(len(live))
    Ps = recorder.nodes[-1][2].copy()
    p_out, R_out = np.zeros((K, 3)), np.zeros((K, 3, 3))
    sig, cov = filter_sigma.copy(), np.zeros((K, 3, 3))
    for k in range(K - 1, -1, -1):
        if k < K - 1:
            G, g, Q = recorder.maps[k]
            e = G @ e + g
            Ps = G @ Ps @ G.T + Q
        p, R, _ = recorder.nodes[k]
        p_out[k] = p + e[lp]
        R_out[k] = exp_so3(e[lt]) @ R
        sig[k, live] = np.sqrt(np.maximum(np.diag(Ps), 0.0))
        cov[k] = Ps[np.ix_(lp, lp)]
    return Smoothed(p_out, Rotation.from_matrix(R_out).as_quat(), sig, cov)
