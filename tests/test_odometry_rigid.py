"""Arun SVD rigid motion (2D and 3D, reflection check) and RANSAC."""
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from visnav.odometry.rigid import RigidError, arun, ransac_rigid


def test_arun_recovers_3d_motion_exactly():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(40, 3)) * [5, 2, 10]
    R = Rotation.from_rotvec([0.1, -0.4, 0.25]).as_matrix()
    t = np.array([0.5, -1.0, 2.0])
    R_est, t_est = arun(a, a @ R.T + t)
    assert np.allclose(R_est, R, atol=1e-12) and np.allclose(t_est, t, atol=1e-12)


def test_arun_2d_and_stacks():
    rng = np.random.default_rng(4)
    a = rng.normal(size=(2, 10, 2))
    th = np.array([0.3, -1.2])
    R = np.stack([[[np.cos(x), -np.sin(x)], [np.sin(x), np.cos(x)]] for x in th])
    t = np.array([[1.0, 2.0], [-3.0, 0.5]])
    b = np.einsum("kij,knj->kni", R, a) + t[:, None]
    R_est, t_est = arun(a, b)
    assert R_est.shape == (2, 2, 2) and np.allclose(R_est, R) and np.allclose(t_est, t)


def test_arun_never_returns_a_reflection():
    """Mirrored point sets have a best orthogonal fit with det -1; the check gives a proper rotation."""
    rng = np.random.default_rng(5)
    a = rng.normal(size=(20, 3))
    b = a * [1, 1, -1]
    R, _ = arun(a, b)
    assert np.isclose(np.linalg.det(R), 1.0)
    R2, _ = arun(a[:, :2], a[:, :2] * [1, -1])
    assert np.isclose(np.linalg.det(R2), 1.0)


def test_arun_rejects_bad_shapes():
    with pytest.raises(RigidError):
        arun(np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(RigidError):
        arun(np.zeros((5, 3)), np.zeros((4, 3)))


def test_ransac_finds_inliers_among_outliers():
    rng = np.random.default_rng(6)
    a = rng.uniform(-10, 10, size=(200, 3))
    R = Rotation.from_rotvec([0.0, 0.3, 0.05]).as_matrix()
    t = np.array([0.2, 0.0, 1.5])
    b = a @ R.T + t + rng.normal(scale=0.01, size=a.shape)
    bad = rng.choice(200, 80, replace=False)
    b[bad] += rng.uniform(-5, 5, size=(80, 3))

    def residual(Rk, tk):
        return np.linalg.norm(np.einsum("kij,nj->kni", Rk, a) + tk[:, None] - b, axis=-1)
    R_est, t_est, inl = ransac_rigid(a, b, residual, 0.05, 200)
    truth = np.ones(200, bool)
    truth[bad] = False
    assert (inl == truth).mean() > 0.97
    assert np.allclose(R_est, R, atol=2e-3) and np.allclose(t_est, t, atol=2e-2)


def test_ransac_needs_enough_matches():
    with pytest.raises(RigidError):
        ransac_rigid(np.zeros((3, 3)), np.zeros((3, 3)), lambda R, t: np.zeros((len(R), 3)), 1.0)
