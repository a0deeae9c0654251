"""Live mode end to end on loopback: an A50 emulator on TCP, an IMU emulator on UDP or an emulated ArduSub
autopilot (pymavlink) write real protocol bytes, `visnav nav --live` navigates, and what it sends back to the
autopilot (or a MAVLink listener) is checked; sources that stop and return; a MAVLink stream without IMU."""
import json
import logging
import math
import socket
import threading
import time

import numpy as np
import pytest

from stereo_rig.dive.dvl import velocity_message
from stereo_rig.core.trajectory import read_tum
from visnav.cli import main
from visnav.devices.emulators import AutopilotEmulator, TcpEmulator, UdpEmulator, a50_json_items, autopilot_items, \
    imu_items
from visnav.devices.mavlink_out import MavlinkListener
from visnav.nav.aiding import AidingConfig
from visnav.nav.filter_config import FilterConfig
from visnav.nav.live import LiveNavigator, LiveOptions, run_live, write_live_outputs
from visnav.nav.navigate import NavInputError

SPEED_M_S = 0.4          # the vehicle moves north at constant speed, level, heading north


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_live_dvl_tcp_imu_udp_to_mavlink(tmp_path):
    t0, seconds = time.time() + 0.5, 3.0
    t_imu = t0 + np.arange(0, seconds, 0.01)
    accel = np.tile([0.0, 0.0, -9.80665], (len(t_imu), 1))
    gyro = np.zeros((len(t_imu), 3))
    t_dvl = t0 + np.arange(0, seconds, 0.2)
    reports = [velocity_message(t, [SPEED_M_S, 0.0, 0.0], k % 7 != 3, 3.0, 0.002, np.eye(3) * 1e-5,
                                since_last_s=0.2) for k, t in enumerate(t_dvl)]
    imu_port, mav_port = _free_udp_port(), _free_udp_port()
    listener = MavlinkListener(f"udpin:127.0.0.1:{mav_port}")
    got = {}
    receiver = threading.Thread(target=lambda: got.update(
        speed=listener.receive(("VISION_SPEED_ESTIMATE",), 15, timeout_s=12.0)))
    receiver.start()
    dvl = TcpEmulator()
    imu = UdpEmulator(("127.0.0.1", imu_port))
    threading.Timer(0.5, lambda: (dvl.start(a50_json_items(reports, speed=3.0)),
                                  imu.start(imu_items(t_imu, accel, gyro, speed=3.0)))).start()
    out = tmp_path / "live.tum"
    code = main(["nav", "--live", "--dvl-tcp", f"127.0.0.1:{dvl.address[1]}", "--imu-udp", f"127.0.0.1:{imu_port}",
                 "--mavlink", f"udpout:127.0.0.1:{mav_port}", "--idle-s", "1.0", "--out", str(out)])
    receiver.join()
    listener.close()
    assert code == 0
    speeds = got["speed"]
    assert len(speeds) >= 10
    late = np.array([[m.x, m.y, m.z] for m in speeds[5:]])
    assert np.allclose(late[:, 0], SPEED_M_S, atol=0.05) and np.all(np.abs(late[:, 1:]) < 0.05)
    traj = read_tum(out)
    assert len(traj) > 10
    north = traj.position_m[-1, 0] - traj.position_m[0, 0]
    assert abs(north - SPEED_M_S * (traj.t_s[-1] - traj.t_s[0])) < 0.3


def _autopilot_run(seconds, yaw_rad=0.0, depth_m=5.0, rate_hz=50.0):
    """Boot times, MAVLink items of a vehicle moving straight ahead at SPEED_M_S, level, at `depth_m`."""
    t = np.arange(0, seconds, 1.0 / rate_hz) + 100.0
    accel = np.tile([0.0, 0.0, -9.80665], (len(t), 1))
    attitude = np.tile([0.0, 0.0, yaw_rad], (len(t), 1))
    return t, autopilot_items(t, accel, np.zeros((len(t), 3)), np.full(len(t), depth_m), attitude)


def _dvl_reports(t_host, valid_every=1):
    return [velocity_message(t, [SPEED_M_S, 0.0, 0.0], True, 3.0, 0.002, np.eye(3) * 1e-5, since_last_s=0.2)
            for t in t_host]


def test_live_on_an_emulated_ardusub(tmp_path):
    """IMU, external pressure and attitude from the autopilot over MAVLink, the DVL over TCP: the vehicle heads
    east (ATTITUDE yaw 90 deg) and moves forward, so the VISION_SPEED_ESTIMATE it gets back is east in its own
    NED frame; depth follows SCALED_PRESSURE2; the message rates are asked for."""
    port = _free_udp_port()
    t_boot, items = _autopilot_run(2.5, yaw_rad=math.pi / 2, depth_m=5.0)
    autopilot = AutopilotEmulator(("127.0.0.1", port))
    dvl = TcpEmulator()
    start = time.time() + 0.3
    reports = _dvl_reports(start + np.arange(0.0, 2.5, 0.2))
    threading.Timer(0.3, lambda: (autopilot.start(items), dvl.start(a50_json_items(reports)))).start()
    out = tmp_path / "live.tum"
    run_live(LiveOptions(out, mavlink=f"udpin:127.0.0.1:{port}", dvl_tcp=f"127.0.0.1:{dvl.address[1]}",
                         idle_s=0.6, stale_s=0.5), FilterConfig(init_window_s=0.5))
    autopilot.close()
    speeds = [msg for _, msg in autopilot.messages("VISION_SPEED_ESTIMATE")]
    assert len(speeds) >= 15 and len(autopilot.messages("VISION_POSITION_DELTA")) >= 14
    late = np.array([[s.x, s.y, s.z] for s in speeds[-8:]])
    assert np.allclose(late[:, 1], SPEED_M_S, atol=0.05) and np.all(np.abs(late[:, [0, 2]]) < 0.05)
    asked = {c.param1 for c in autopilot.commands if c.command == 511}       # MAV_CMD_SET_MESSAGE_INTERVAL
    assert {27, 30, 137} <= asked                                            # RAW_IMU, ATTITUDE, SCALED_PRESSURE2
    traj = read_tum(out)
    assert np.allclose(traj.position_m[:, 2], 5.0, atol=0.1)
    east = traj.position_m[-1, 1] - traj.position_m[0, 1]
    assert abs(east - SPEED_M_S * (traj.t_s[-1] - traj.t_s[0])) < 0.15
    summary = json.loads(out.with_name("live.nav.json").read_text())
    assert summary["inputs"]["autopilot_imu"]["source"] == "mavlink-SCALED_IMU"
    assert any("latency" in n for n in summary["notes"])


def test_sources_that_stop_and_return_are_logged_and_resumed(tmp_path, caplog):
    """The autopilot's stream pauses for 0.8 s and the DVL's TCP server goes away and comes back on its port:
    both are logged as stopped, then as resumed, the DVL link is reopened, and the aided velocity goes on after."""
    port = _free_udp_port()
    t_boot, items = _autopilot_run(2.8)
    autopilot = AutopilotEmulator(("127.0.0.1", port))
    first = TcpEmulator()
    dvl_port = first.address[1]
    start = time.time() + 0.3
    t_dvl = start + np.arange(0.0, 2.8, 0.2)
    before, after = _dvl_reports(t_dvl[t_dvl < start + 1.0]), _dvl_reports(t_dvl[t_dvl >= start + 1.8])

    def second_dvl():
        first.wait()
        TcpEmulator(port=dvl_port).start(a50_json_items(after))      # from when the host reconnects
    threading.Timer(0.3, lambda: (autopilot.start(items, pause=(1.0, 1.8)), first.start(a50_json_items(before)),
                                  threading.Thread(target=second_dvl, daemon=True).start())).start()
    with caplog.at_level(logging.WARNING):
        run_live(LiveOptions(tmp_path / "live.tum", mavlink=f"udpin:127.0.0.1:{port}",
                             dvl_tcp=f"127.0.0.1:{dvl_port}", idle_s=1.2, stale_s=0.5), FilterConfig(init_window_s=0.5))
    autopilot.close()
    text = caplog.text
    for source in ("autopilot imu", "autopilot depth", "autopilot attitude", "dvl"):
        assert f"{source}: stopped" in text and f"{source}: resumed after" in text, source
    speeds = [msg for _, msg in autopilot.messages("VISION_SPEED_ESTIMATE")]
    resumed = [s for s in speeds if s.usec * 1e-6 > start + 1.9]
    assert len(resumed) >= 5 and abs(resumed[-1].x - SPEED_M_S) < 0.05
    assert sum(c.command == 511 for c in autopilot.commands) >= 6             # asked again when the IMU returned


def test_mavlink_stream_without_imu_is_a_clear_error(tmp_path):
    port = _free_udp_port()
    _, items = _autopilot_run(1.0)
    autopilot = AutopilotEmulator(("127.0.0.1", port))
    threading.Timer(0.3, lambda: autopilot.start([(t, m) for t, m in items if m.get_type() != "SCALED_IMU"])).start()
    with pytest.raises(NavInputError, match=r"no usable IMU message.*got ATTITUDE x\d+, HEARTBEAT x\d+, "
                                            r"SCALED_PRESSURE2 x\d+"):
        run_live(LiveOptions(tmp_path / "live.tum", mavlink=f"udpin:127.0.0.1:{port}", idle_s=0.6),
                 FilterConfig(init_window_s=0.5))
    autopilot.close()


def _seabed_pair(texture, cam_xy_m, size=(320, 240), f_px=300.0, baseline_m=0.1, altitude_m=2.0, px_per_m=400.0):
    """Left and right images of a flat textured seabed `altitude_m` below a downward camera at `cam_xy_m`
    (camera frame x, y), rectified pinhole cameras, the right one `baseline_m` along x."""
    import cv2

    w, h = size
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    images = []
    for dx in (0.0, baseline_m):
        X = (u - w / 2) * altitude_m / f_px + cam_xy_m[0] + dx
        Y = (v - h / 2) * altitude_m / f_px + cam_xy_m[1]
        mx, my = (X * px_per_m + texture.shape[1] / 2).astype(np.float32), (Y * px_per_m + texture.shape[0] / 2)
        images.append(cv2.remap(texture, mx, my.astype(np.float32), cv2.INTER_LINEAR))
    return images


def test_live_vision_from_pairs_being_written(tmp_path):
    """No DVL: a capture writes stereo pairs into the dive folder while the live navigation runs; their
    odometry velocities aid the filter (a downward camera, image x to starboard), and the velocity sent to the
    autopilot is the vehicle's, forward = north."""
    import cv2
    from stereo_rig.calibration import StereoCalibration, write_calibration_yaml
    from stereo_rig.dive.info import DiveInfo, Mount, write_dive_info
    from stereo_rig.dive.pairs import PairWriter

    dive = tmp_path / "dive"
    dive.mkdir()
    K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
    write_calibration_yaml(StereoCalibration((320, 240), K, np.zeros(5), K, np.zeros(5), np.eye(3),
                                             np.array([-0.1, 0, 0]), rectified_input=True), dive / "calibration.yaml")
    write_dive_info(dive, DiveInfo("live", time.time(), sensors={"stereo": Mount((0, 0, 0), (0, 0, 90))}))
    rng = np.random.default_rng(3)
    texture = cv2.GaussianBlur((rng.random((1600, 1600)) * 255).astype(np.uint8), (0, 0), 2.0)
    texture = cv2.normalize(texture, None, 0, 255, cv2.NORM_MINMAX)
    port = _free_udp_port()
    _, items = _autopilot_run(2.8, depth_m=2.0)
    autopilot = AutopilotEmulator(("127.0.0.1", port))

    def capture():
        with PairWriter(dive / "stereo") as writer:
            t0 = time.time()
            for k in range(14):                         # 5 Hz; camera y is the vehicle's aft: moving forward, y falls
                time.sleep(max(0.0, t0 + 0.2 * k - time.time()))
                t = time.time()
                left, right = _seabed_pair(texture, (0.0, -SPEED_M_S * (t - t0)))
                writer.write(left, right, t, t, 0.002)
    threading.Timer(0.3, lambda: (autopilot.start(items), threading.Thread(target=capture, daemon=True).start())).start()
    out = tmp_path / "live.tum"
    quick = FilterConfig(init_window_s=0.5, aiding=AidingConfig(rise_s=0.3))      # vision taken after 0.3 s
    run_live(LiveOptions(out, mavlink=f"udpin:127.0.0.1:{port}", pairs=dive, mounts=dive, idle_s=0.8, stale_s=0.5),
             quick)
    autopilot.close()
    summary = json.loads(out.with_name("live.nav.json").read_text())
    assert summary["accepted_updates"].get("vision", 0) >= 8
    assert "vision" in [e["source"] for e in summary["timeline"]]
    speeds = [msg for _, msg in autopilot.messages("VISION_SPEED_ESTIMATE")]
    late = np.array([[s.x, s.y] for s in speeds[-5:]])
    assert np.allclose(late[:, 0], SPEED_M_S, atol=0.08) and np.all(np.abs(late[:, 1]) < 0.08)


def test_first_gps_fix_sets_the_origin_and_frees_the_position(tmp_path):
    """LiveNavigator alone: at rest, a fix after the start sets the local origin (noted), the horizontal position
    becomes unknown until fixes pin it, and an invalid fix (no 3D fix) is not fused."""
    from visnav.devices.mavlink_in import Fix

    live = LiveNavigator({}, FilterConfig(init_window_s=0.5))
    for k in range(400):                                    # 4 s at 100 Hz; fixes at 10 Hz from 0.6 s
        t = 1000.0 + 0.01 * k
        live.add("imu", (t, [0.0, 0.0, -9.80665, 0.0, 0.0, 0.0]))
        if k >= 60 and k % 10 == 0:
            live.add("gps", Fix(t, 48.0 + 1e-5 * (k >= 300), -124.0, 1, 1.0) if k != 70 else Fix(t, 0, 0, 0, 1.0))
    assert live.origin.lat_lon == (48.0, -124.0) and any("origin: first GPS fix" in n for n in live.notes)
    kf = live.nav.kf
    assert kf.accepted.get("gps", 0) >= 15
    assert 0.3 < kf.nav.p_n[0] < 1.2                        # pulled towards the last fixes, 1.1 m north
    written = write_live_outputs(tmp_path / "live.tum", live, live.result(), {}, {})
    assert {p.name for p in written} >= {"live.tum", "live.geojson", "live.gpx", "live.nav.json"}


def test_bad_live_value_is_one_line_naming_the_flag(tmp_path, capsys):
    code = main(["nav", "--live", "--mavlink", "udpin:127.0.0.1:0", "--water-density", "1.025", "--out",
                 str(tmp_path / "x.tum")])
    assert code == 1 and "--water-density 1.025 is outside [990, 1050]" in capsys.readouterr().err


def test_a_gps_receiver_over_udp_sets_the_origin_at_the_surface(tmp_path):
    """The autopilot at the surface (no depth aid below 0.5 m) and a GPS receiver sending NMEA over UDP: its
    first fix sets the local origin, later fixes aid the filter, and the outputs are georeferenced."""
    from stereo_rig.dive.gps import gga_sentence
    mav_port, gps_port = _free_udp_port(), _free_udp_port()
    _, items = _autopilot_run(2.5, depth_m=0.1)
    autopilot = AutopilotEmulator(("127.0.0.1", mav_port))
    gps = UdpEmulator(target=("127.0.0.1", gps_port))
    fixes = [(0.1, (gga_sentence(time.time() + 0.3 + 0.1 * k, 48.38614, -124.63057, 0.0, 1, 9, 0.9) + "\r\n").encode())
             for k in range(12)]                         # 10 Hz, within the autopilot's 2.5 s
    threading.Timer(0.3, lambda: (autopilot.start(items), gps.start(fixes))).start()
    out = tmp_path / "live.tum"
    run_live(LiveOptions(out, mavlink=f"udpin:127.0.0.1:{mav_port}", gps_udp=f"127.0.0.1:{gps_port}", idle_s=0.6,
                         stale_s=0.5), FilterConfig(init_window_s=0.5))
    autopilot.close()
    summary = json.loads(out.with_name("live.nav.json").read_text())
    assert summary["accepted_updates"].get("gps", 0) >= 4 and summary["inputs"]["gps"]["kept"] >= 10
    assert summary["origin_lat_lon_deg"] == pytest.approx([48.38614, -124.63057], abs=1e-6)
    assert out.with_name("live.geojson").exists() and out.with_name("live.gpx").exists()
