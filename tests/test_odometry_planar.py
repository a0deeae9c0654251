"""Planar odometry: a downward camera over a flat textured floor moved by a known 2D motion."""
import cv2
import numpy as np
import pytest

from visnav.odometry.planar import PlanarOdometry

F, W, H = 400.0, 480, 360
CX, CY = W / 2, H / 2


def _floor(seed=0):
    rng = np.random.default_rng(seed)
    big = rng.uniform(0, 255, (H // 4, W // 4)).astype(np.float32)
    img = cv2.resize(big, (W, H), interpolation=cv2.INTER_CUBIC) * 0.6
    img += cv2.GaussianBlur(rng.uniform(0, 255, (H, W)).astype(np.float32), (0, 0), 1.2) * 0.4
    return np.clip(img, 0, 255).astype(np.uint8)


def _moved(prev, tx_m, ty_m, yaw_rad, altitude_m):
    """The view after the camera moved by (tx, ty) m in its x-y plane and turned by yaw about its axis."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    R = np.array([[c, -s], [s, c]])
    shift = np.array([CX, CY]) - R @ [CX, CY] + F * np.array([tx_m, ty_m]) / altitude_m
    M = np.hstack([R, shift[:, None]])                     # curr pixel -> prev pixel
    return cv2.warpAffine(prev, M, (W, H), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)


@pytest.mark.parametrize("tx,ty,yaw_deg", [(0.05, -0.12, 0.0), (-0.1, 0.02, 6.0)])
def test_planar_motion_in_metres_and_yaw(tx, ty, yaw_deg):
    alt = 1.0
    prev = _floor()
    curr = _moved(prev, tx, ty, np.radians(yaw_deg), alt)
    vo = PlanarOdometry((F, F, CX, CY))
    m = vo.motion(vo.frame(prev, alt), vo.frame(curr, alt))
    assert m.valid and m.inliers > 50
    assert m.T_p_c[0, 3] == pytest.approx(tx, abs=0.02 * max(abs(tx), abs(ty)))
    assert m.T_p_c[1, 3] == pytest.approx(ty, abs=0.02 * max(abs(tx), abs(ty)))
    assert np.degrees(np.arctan2(m.T_p_c[1, 0], m.T_p_c[0, 0])) == pytest.approx(yaw_deg, abs=0.1)
    assert m.observed == (True, True, True, False, False, True)
    assert np.all(np.isnan(m.covariance[3:5, 3:5])) and m.covariance[0, 0] > 0 and m.covariance[5, 5] > 0


def test_planar_scale_follows_altitude_and_needs_it():
    prev = _floor(1)
    curr = _moved(prev, 0.1, 0.0, 0.0, 2.0)                # 0.1 m at 2 m altitude: 20 px
    vo = PlanarOdometry((F, F, CX, CY))
    m = vo.motion(vo.frame(prev, 2.0), vo.frame(curr, 2.0))
    assert m.T_p_c[0, 3] == pytest.approx(0.1, rel=0.02)
    m1 = vo.motion(vo.frame(prev, 1.0), vo.frame(curr, 1.0))     # the same pixels at half the altitude
    assert m1.T_p_c[0, 3] == pytest.approx(0.05, rel=0.02)
    blind = vo.motion(vo.frame(prev, float("nan")), vo.frame(curr, 2.0))
    assert not blind.valid and "altitude" in blind.reason


def test_the_dvl_altitude_is_read_only_from_a_declared_dvl_stream(tmp_path):
    from stereo_rig.dive.dvl import velocity_message, write_dvl_jsonl
    from stereo_rig.dive.info import Dive, DiveInfo, Mount, write_dive_info
    from visnav.odometry.planar import dive_altitude
    from visnav.odometry.sequences import SequenceError
    write_dvl_jsonl(tmp_path / "nav/dvl.jsonl", [{**velocity_message(10.0 + k, [0.1, 0, 0], True, 2.0, 0.01),
                                                  "host_time_s": 10.0 + k} for k in range(3)])
    write_dive_info(tmp_path, DiveInfo("d", 10.0, sensors={"stereo": Mount((0, 0, 0.3))}))
    with pytest.raises(SequenceError, match=r"no DVL stream .*\[sensors.dvl\]"):
        dive_altitude(Dive(tmp_path))
    write_dive_info(tmp_path, DiveInfo("d", 10.0, sensors={"stereo": Mount((0, 0, 0.3)), "dvl": Mount((0, 0, 0.1))}))
    t, alt, offset = dive_altitude(Dive(tmp_path))
    assert len(t) == 3 and alt == pytest.approx(2.0) and offset == pytest.approx(0.2)
