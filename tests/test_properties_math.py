"""Property tests of the maths (Hypothesis; profiles and example counts as tests/fuzzing.py):
- SVD ego-motion (Arun's method) recovers random rigid motions exactly from noise-free points, whatever their
  order;
- the navigation filter's error covariance stays symmetric positive definite after every prediction and update
  over long synthetic runs, whatever sensors aid it;
- disparity -> cloud -> disparity is the identity for random rectified rigs.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from fuzzing import SCALE, examples
from visnav.odometry.rigid import arun

# ---------------------------------------------------------------------------------------------- Arun


@st.composite
def rigid_problem(draw, d: int = 3):
    """(a (N, d), R, t): well-spread points (not all on a line) and a random rigid motion."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    n = draw(st.integers(d, 40))
    scale = draw(st.sampled_from([0.01, 1.0, 100.0]))
    a = rng.normal(0, scale, (n, d)) + rng.normal(0, 10 * scale, d)
    sv = np.linalg.svd(a - a.mean(axis=0), compute_uv=False)
    assume(sv[1] > 1e-3 * sv[0])                     # collinear points leave a rotation about their line free
    if d == 3:
        R = Rotation.random(random_state=seed).as_matrix()
    else:
        angle = rng.uniform(-np.pi, np.pi)
        R = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    t = rng.normal(0, 10 * scale, d)
    return a, R, t


@examples(60)
@pytest.mark.parametrize("d", [2, 3])
@given(data=st.data())
def test_arun_recovers_a_rigid_motion_exactly(d, data):
    a, R, t = data.draw(rigid_problem(d))
    b = a @ R.T + t
    R_est, t_est = arun(a, b)
    np.testing.assert_allclose(R_est, R, atol=1e-9)
    np.testing.assert_allclose(t_est, t, atol=1e-9 * max(1.0, np.abs(a).max()))
    assert np.linalg.det(R_est) == pytest.approx(1.0, abs=1e-12)


@examples(60)
@given(data=st.data())
def test_arun_does_not_depend_on_the_order_of_the_points(data):
    a, R, t = data.draw(rigid_problem())
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    b = a @ R.T + t + rng.normal(0, 0.01, a.shape)    # with noise too: the estimate, not only the truth
    w = rng.uniform(0.1, 1.0, len(a))
    order = rng.permutation(len(a))
    for weights in (None, w):
        R1, t1 = arun(a, b, weights)
        R2, t2 = arun(a[order], b[order], None if weights is None else weights[order])
        np.testing.assert_allclose(R2, R1, atol=1e-10)
        np.testing.assert_allclose(t2, t1, atol=1e-10 * max(1.0, np.abs(a).max()))


# ---------------------------------------------------------------------------------------------- filter covariance

def _watch_covariance(monkeypatch) -> list:
    """Checks the filter's P after every prediction (flush), reset (transition) and update; returns the list of
    (worst relative asymmetry, smallest eigenvalue / largest of the estimated states) seen, one per check.
    States configured with no uncertainty (a DVL scale sigma of 0: not estimated) must keep exactly none."""
    from visnav.nav import eskf
    seen, fixed = [], {}

    def check(kf):
        P = kf.P
        off = fixed.setdefault(id(kf), np.diag(P) == 0)
        scale = np.abs(P).max()
        asym = np.abs(P - P.T).max() / scale
        assert np.isfinite(P).all(), "covariance not finite"
        assert asym < 1e-9, f"covariance not symmetric: relative asymmetry {asym:.2g}"
        assert not P[off].any() and not P[:, off].any(), "a state that is not estimated gained a covariance"
        live = P[np.ix_(~off, ~off)]
        np.linalg.cholesky(live)                   # raises LinAlgError unless positive definite
        eig = np.linalg.eigvalsh(0.5 * (live + live.T))
        assert eig[0] > 0, f"covariance not positive definite: smallest eigenvalue {eig[0]:.3g}"
        seen.append((asym, eig[0] / eig[-1]))

    def wrap(name):
        original = getattr(eskf.ErrorStateKF, name)

        def wrapped(self, *args, **kwargs):
            out = original(self, *args, **kwargs)
            check(self)
            return out
        monkeypatch.setattr(eskf.ErrorStateKF, name, wrapped)

    for name in ("flush", "update", "transition"):
        wrap(name)
    return seen


def _navigate(monkeypatch, length_m, seed, sensors, outages, speed_m_s=0.5, dvl_calibration=True):
    from dataclasses import replace

    from visnav.nav.eskf import DvlErrors
    from visnav.nav.navigate import navigate
    from visnav.nav.synthetic import SensorGrade, matched_config, simulate, transect_motion
    grade = SensorGrade(imu_rate_hz=25.0)
    run = simulate(transect_motion(length_m=length_m, speed_m_s=speed_m_s), 20.0, grade, seed=seed,
                   sensors=sensors, dvl_outages=outages)
    config = matched_config(grade)
    if dvl_calibration:                             # the DVL's scale and mounting estimated too: all 24 states
        config = replace(config, dvl=DvlErrors(scale_sigma=0.01, misalignment_sigma_deg=(1.0, 1.0, 1.0)))
    seen = _watch_covariance(monkeypatch)
    result = navigate(run.streams, run.mounts, config, "auto")
    assert np.isfinite(result.p_n).all()
    return seen


def test_filter_covariance_stays_symmetric_positive_definite_over_a_long_run(monkeypatch):
    """A 200 s transect at 25 Hz (5000 IMU samples; SCALE x longer, up to 20 x, in the long profile), every one of
    the 24 error states estimated, the DVL lost for 40 s in the middle."""
    seen = _navigate(monkeypatch, 100.0 * min(SCALE, 20), 7, ("dvl", "vision", "depth", "mag", "gps"),
                     [(80.0, 120.0)])
    assert len(seen) > 2000
    assert max(s[0] for s in seen) < 1e-9 and min(s[1] for s in seen) > 0


@examples(3)
@given(seed=st.integers(0, 10_000),
       sensors=st.sets(st.sampled_from(["dvl", "vision", "depth", "mag", "gps"]), min_size=1).map(sorted),
       outage=st.tuples(st.floats(0, 40), st.floats(1, 40)), speed=st.sampled_from([0.2, 0.5, 1.0]),
       dvl_calibration=st.booleans())
def test_filter_covariance_stays_positive_definite_whatever_aids_it(monkeypatch, seed, sensors, outage, speed,
                                                                   dvl_calibration):
    seen = _navigate(monkeypatch, 30.0 * speed, seed, tuple(sensors), [(outage[0], outage[0] + outage[1])], speed,
                     dvl_calibration)
    assert seen


# ---------------------------------------------------------------------------------------------- disparity -> cloud

@st.composite
def rectified_rig(draw):
    """A StereoCalibration of a raw rig (random intrinsics, small rotation, baseline), rectified by OpenCV."""
    from stereo_rig.calibration import StereoCalibration
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    w, h = draw(st.sampled_from([(160, 120), (320, 240), (613, 185)]))

    def K():
        f = rng.uniform(300, 1500)
        return np.array([[f, 0, w / 2 + rng.uniform(-20, 20)], [0, f * rng.uniform(0.98, 1.02),
                         h / 2 + rng.uniform(-20, 20)], [0, 0, 1]])
    R = Rotation.from_rotvec(rng.normal(0, 0.02, 3)).as_matrix()
    T = np.array([-rng.uniform(0.05, 0.6), rng.normal(0, 0.005), rng.normal(0, 0.005)])
    return StereoCalibration((w, h), K(), np.zeros(5), K(), np.zeros(5), R, T).rectify()


@examples(40)
@given(rig=rectified_rig(), data=st.data())
def test_disparity_to_cloud_to_disparity_is_the_identity(rig, data):
    from recon.cloud import disparity_cloud
    w, h = rig.image_size
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    disparity = rng.uniform(1.0, 200.0, (h, w)).astype(np.float32)
    disparity[rng.random((h, w)) < 0.2] = np.nan                  # unmatched pixels
    cloud = disparity_cloud(disparity, rig.Q, np.zeros((h, w), np.uint8))
    ys, xs = np.nonzero(np.isfinite(disparity))
    assert len(cloud) == len(xs) and cloud.behind == 0
    X = np.hstack([cloud.points, np.ones((len(cloud), 1))])
    u1, v1, s1 = (rig.P1 @ X.T)
    u2, _, s2 = (rig.P2 @ X.T)
    np.testing.assert_allclose(u1 / s1, xs, atol=1e-3)
    np.testing.assert_allclose(v1 / s1, ys, atol=1e-3)
    np.testing.assert_allclose(u1 / s1 - u2 / s2, disparity[ys, xs], rtol=1e-5, atol=1e-3)
