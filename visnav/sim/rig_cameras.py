"""The simulator's stereo cameras as capture back-ends (stereo_rig.cameras.SimulatedCamera).

A scenario's world, vehicle path and rig render each frame at the time the trigger fires: host time
t_s maps to dive time t_s - t0_s, where t0_s is the host time of the first acquisition.
"""
from __future__ import annotations

import numpy as np

from stereo_rig.calibration import StereoCalibration
from stereo_rig.cameras import SimulatedCamera
from visnav.sim.camera_render import render_view
from visnav.sim.moving import body_rows
from visnav.sim.scenario import ScenarioConfig
from visnav.sim.simulate import rng_for
from visnav.sim.vehicle import plan_path
from visnav.sim.world import make_world


def simulated_rig(s: ScenarioConfig, t0_s: float | None = None) -> tuple[SimulatedCamera, SimulatedCamera, StereoCalibration]:
    """(left, right, calibration) of the scenario's rig; the right camera fires the scenario's offset later."""
    if s.stereo is None:
        raise ValueError("the scenario has no [stereo] section: no cameras to simulate")
    world = make_world(s.world)
    path = plan_path(s.trajectory, world.seabed_depth_m, rng_for(s.dive.seed, "trajectory"))
    calib, st = s.stereo.calibration(), s.stereo
    T_right_left = np.eye(4)
    T_right_left[:3, :3], T_right_left[:3, 3] = calib.R, calib.T
    T_body_cam = {"left": st.mount.T_body_sensor, "right": st.mount.T_body_sensor @ np.linalg.inv(T_right_left)}
    intrinsics = {"left": (calib.K1, calib.D1), "right": (calib.K2, calib.D2)}
    rng, start = rng_for(s.dive.seed, "stereo"), [t0_s]

    def camera(side: str, delay_s: float) -> SimulatedCamera:
        def render(t_s: float, exposure_s: float, gain_db: float) -> np.ndarray:
            if start[0] is None:
                start[0] = t_s - delay_s
            t = t_s - start[0] + (st.capture_window_s or (0.0, 0.0))[0]
            T_world_body = path.state(t).T_world_body()[0]
            K, D = intrinsics[side]
            image, _ = render_view(world, T_world_body @ T_body_cam[side], K, D, calib.image_size, s.water,
                                   float(s.turbidity.at(t)), exposure_s * 10 ** (gain_db / 20), rng, T_world_body,
                                   body_rows(s.moving, t))
            return image
        return SimulatedCamera(render, f"simulated {side} camera", delay_s=delay_s)

    left, right = camera("left", 0.0), camera("right", st.right_time_offset_s)
    # one render now compiles the kernels (seconds on a fresh machine), so the first grab is not late
    render_view(world, path.state(0.0).T_world_body()[0] @ T_body_cam["left"], calib.K1, calib.D1,
                calib.image_size, s.water, 0.0, st.exposure_s, np.random.default_rng(0))
    return left, right, calib
