"""Moving bodies ([[moving]]): their paths, the cameras seeing them in front of the seabed, their truth file, and
the scenario's key checks."""
import csv

import numpy as np
import pytest

from stereo_rig.core.config import ConfigError, load_section
from visnav.sim.camera_render import WaterConfig, pixel_rays, render_view
from visnav.sim.moving import MOVING_TRUTH, MovingBodyConfig, body_rows, view_shares
from visnav.sim.scenario import scenario_from_dict
from visnav.sim.simulate import Progress, simulate
from visnav.sim.world import WorldConfig, make_world

SIZE = (160, 120)
K = np.array([[150.0, 0, 79.5], [0, 150.0, 59.5], [0, 0, 1]])
D = np.zeros(5)
FLOOR_M, CAMERA_M = 4.0, 2.0


@pytest.fixture(scope="module")
def flat():
    return make_world(load_section(WorldConfig, {"size_m": [10.0, 10.0], "wreck": False, "undulation_m": 0.0,
                                                 "ripple_height_m": 0.0, "rocks_per_100m2": 0.0, "depth_m": FLOOR_M}))


def down_looking(north=0.0, east=0.0, z=CAMERA_M):
    T = np.eye(4)
    T[:3, :3] = np.column_stack([[0, 1, 0], [-1, 0, 0], [0, 0, 1]])  # image top towards north
    T[:3, 3] = [north, east, z]
    return T


def body(**keys):
    return load_section(MovingBodyConfig, keys, "[[moving]][0]")


def test_a_sphere_below_the_camera_hides_the_seabed_where_its_disc_projects(flat):
    centre, radius = np.array([0.3, -0.2, 3.0]), 0.35
    rows = body_rows((body(start_ned_m=list(centre), radii_m=[radius] * 3, colour_rgb=[0.9, 0.1, 0.1]),), 0.0)
    T = down_looking()
    args = (flat, T, K, D, SIZE, WaterConfig(), 0.0, 0.005)
    with_body, depth = render_view(*args, np.random.default_rng(0), bodies=rows)
    without, floor = render_view(*args, np.random.default_rng(0))
    # expected pixels: rays passing within `radius` of the centre, and the range to the sphere along them
    rays = pixel_rays(K, D, SIZE) @ T[:3, :3].T
    oc = centre - T[:3, 3]
    along = rays @ oc
    miss2 = oc @ oc - along ** 2
    inside = (miss2 < radius ** 2).reshape(SIZE[1], SIZE[0])
    expected = (along - np.sqrt(np.maximum(radius ** 2 - miss2, 0))) * pixel_rays(K, D, SIZE)[:, 2]
    edge = np.abs(np.sqrt(miss2) - radius).reshape(inside.shape) < 0.01
    core, clear = inside & ~edge, ~inside & ~edge
    assert 0.1 < inside.mean() < 0.5
    np.testing.assert_allclose(depth[core], expected.reshape(inside.shape)[core], rtol=1e-5)
    np.testing.assert_allclose(depth[clear], floor[clear], rtol=1e-6)
    np.testing.assert_allclose(floor, FLOOR_M - CAMERA_M, rtol=1e-6)
    # the image changes where the sphere is (it is red: red over blue) and nowhere a blur radius away
    far = ~np.array([[inside[max(i - 4, 0):i + 5, max(j - 4, 0):j + 5].any() for j in range(SIZE[0])]
                     for i in range(SIZE[1])])
    assert np.array_equal(with_body[far], without[far])
    bgr = with_body[core].astype(float)
    assert (bgr[:, 2] > 1.5 * bgr[:, 0]).mean() > 0.9
    assert view_shares(rows, T, pixel_rays(K, D, SIZE), depth)[0] == pytest.approx(inside.mean(), abs=0.01)


def test_an_ellipsoid_turns_its_long_axis_to_its_course_and_a_body_behind_the_camera_is_unseen(flat):
    b = body(start_ned_m=[0.0, 0.0, 3.0], radii_m=[0.6, 0.1, 0.1], velocity_ned_m_s=[0.0, 0.3, 0.0])
    _, depth = render_view(flat, down_looking(), K, D, SIZE, WaterConfig(), 0.0, 0.005, np.random.default_rng(0),
                           bodies=body_rows((b,), 0.0))
    hit = depth < FLOOR_M - CAMERA_M - 1e-3
    rows, cols = np.nonzero(hit)
    # moving east: long along east, which is the image x axis (image top towards north)
    assert np.ptp(cols) > 3 * np.ptp(rows)
    above = body(start_ned_m=[0.0, 0.0, 1.0], radii_m=[0.3, 0.3, 0.3])
    _, depth = render_view(flat, down_looking(), K, D, SIZE, WaterConfig(), 0.0, 0.005, np.random.default_rng(0),
                           bodies=body_rows((above,), 0.0))
    np.testing.assert_allclose(depth, FLOOR_M - CAMERA_M, rtol=1e-6)


def test_paths_drift_circle_and_oscillate_with_their_derivative_as_velocity():
    b = body(start_ned_m=[1.0, 2.0, 5.0], velocity_ned_m_s=[0.2, 0.0, 0.0], circle_radius_m=0.5,
             circle_period_s=8.0, oscillation_m=[0.0, 0.0, 0.1], oscillation_period_s=3.0, window_s=[10.0, 30.0])
    p, v = b.centre(np.array([10.0, 12.0, 12.001]))
    assert p[0] == pytest.approx([1.5, 2.0, 5.0])                    # phase 0: radius towards north
    assert p[1] == pytest.approx([1.0 + 0.4, 2.5, 5.0 + 0.1 * np.sin(2 * np.pi * 2 / 3)])   # a quarter turn
    np.testing.assert_allclose((p[2] - p[1]) / 0.001, v[1], atol=2e-3)
    assert b.present([9.9, 10.0, 30.0, 30.1]).tolist() == [False, True, True, False]
    assert body_rows((b,), 5.0).shape == (0, 20) and body_rows((b,), 20.0).shape == (1, 20)
    heading = np.degrees(b.heading_rad(v[1:2])[0])
    assert heading == pytest.approx(np.degrees(np.arctan2(v[1, 1], v[1, 0])))


def test_a_dive_with_a_body_writes_its_truth_per_pair(tmp_path):
    doc = {"dive": {"name": "fish", "seed": 1},
           "world": {"size_m": [10.0, 6.0], "depth_m": FLOOR_M, "grid_spacing_m": 0.04, "wreck": False,
                     "rocks_per_100m2": 0.0, "soft_fraction": 0.0, "undulation_m": 0.0},
           "trajectory": {"start_ne_m": [-3.0, 0.0], "survey_start_ne_m": [-3.0, 0.0], "line_length_m": 4.0,
                          "n_lines": 1, "altitude_m": 2.0, "surface_s": 1.0, "descent_speed_m_s": 1.0,
                          "return_home": False},
           "turbidity": {"base": 0.0},
           "stereo": {"image_size_px": [96, 72], "focal_px": 90.0, "rate_hz": 2.0, "capture_window_s": [8.0, 9.5]},
           "moving": [{"name": "fish", "start_ned_m": [-2.5, 0.0, 3.3], "radii_m": [0.3, 0.15, 0.15],
                       "velocity_ned_m_s": [0.4, 0.0, 0.0], "window_s": [8.0, 9.2]}]}
    out = tmp_path / "dive"
    simulate(scenario_from_dict(doc, "fish"), out, progress=Progress(enabled=False))
    rows = list(csv.DictReader((out / MOVING_TRUTH).open()))
    assert [int(r["pair"]) for r in rows] == [0, 1, 2]                  # pair 3 (9.5 s) is after the window
    assert rows[0]["body"] == "fish" and float(rows[0]["radius_m"]) == 0.3
    assert float(rows[1]["north_m"]) - float(rows[0]["north_m"]) == pytest.approx(0.2)
    assert all(0.0 < float(r["left_view_share"]) < 0.6 for r in rows)


@pytest.mark.parametrize("moving, key", [
    ([{"start_ned_m": [0.0, 0.0, 3.0], "size_m": 1.0}], "size_m"),
    ([{"start_ned_m": [0.0, 0.0, 3.0], "radii_m": [0.5, 0.0, 0.2]}], "radii_m"),
    ([{"start_ned_m": [0.0, 0.0, 3.0], "colour_rgb": [1.5, 0.0, 0.0]}], "colour_rgb"),
    ([{"start_ned_m": [0.0, 3.0]}], "start_ned_m"),
    ([{"radii_m": [0.5, 0.5, 0.5]}], "start_ned_m"),
    ([{"start_ned_m": [0.0, 0.0, 3.0], "window_s": [5.0, 2.0]}], "window_s"),
    ([{"start_ned_m": [0.0, 0.0, 3.0], "circle_period_s": 0.0}], "circle_period_s"),
    ([{"start_ned_m": [0.0, 0.0, 3.0], "follow_course": "yes"}], "follow_course"),
    ([{"name": "a", "start_ned_m": [0.0, 0.0, 3.0]}, {"name": "a", "start_ned_m": [1.0, 0.0, 3.0]}], "name"),
    ({"start_ned_m": [0.0, 0.0, 3.0]}, r"\[\[moving\]\]"),
])
def test_bad_moving_rows_fail_naming_the_key(moving, key):
    with pytest.raises(ConfigError, match=key) as err:
        scenario_from_dict({"moving": moving}, "bad.toml")
    assert "bad.toml" in str(err.value)


def test_moving_rows_load_with_defaults_and_a_scenario_without_them_has_none():
    s = scenario_from_dict({"moving": [{"start_ned_m": [1.0, 2.0, 3.0]}, {"start_ned_m": [0.0, 0.0, 2.0],
                                                                          "name": "diver"}]})
    assert len(s.moving) == 2 and s.moving[0].radii_m == MovingBodyConfig().radii_m
    assert s.moving[1].name == "diver" and scenario_from_dict({}).moving == ()


def test_a_toml_array_of_tables_is_read():
    import tomllib
    doc = tomllib.loads('[[moving]]\nname = "fish"\nstart_ned_m = [1.0, 0.0, 4.0]\n'
                        '[[moving]]\nname = "diver"\nstart_ned_m = [0.0, 0.0, 3.0]\nradii_m = [0.9, 0.3, 0.2]\n')
    s = scenario_from_dict(doc, "two.toml")
    assert [b.name for b in s.moving] == ["fish", "diver"] and s.moving[1].radii_m == (0.9, 0.3, 0.2)
