"""Live mode end to end on loopback: an A50 emulator on TCP and an IMU emulator on UDP write real protocol
bytes, `visnav nav --live` navigates, and a MAVLink listener (standing in for ArduSub) checks what arrives."""
import socket
import threading
import time

import numpy as np

from stereo_rig.dive.dvl import velocity_message
from stereo_rig.core.trajectory import read_tum
from visnav.cli import main
from visnav.devices.emulators import TcpEmulator, UdpEmulator, a50_json_items, imu_items
from visnav.devices.mavlink_out import MavlinkListener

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
