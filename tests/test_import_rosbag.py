"""`visnav import rosbag`: ROS 1 and ROS 2 bags the tests write with rosbags' writers, and the A50 bags."""
import json
import math

import cv2
import numpy as np
import pytest

from stereo_rig.calibration import load_calibration
from stereo_rig.core.config import ConfigError
from stereo_rig.dive.attitude import read_attitude_csv
from stereo_rig.dive.depth import read_depth_csv
from stereo_rig.dive.dvl import read_dvl_jsonl
from stereo_rig.dive.gps import read_gps_nmea
from stereo_rig.dive.imu import read_imu_csv
from stereo_rig.dive.info import Dive
from stereo_rig.dive.mag import read_mag_csv
from stereo_rig.dive.pairs import PairReader
from visnav.cli import main
from visnav.importers.dive_writer import LogImportError
from visnav.importers.ros_images import match_stamps
from visnav.importers.rosbag import read_rosbag

pytest.importorskip("rosbags")
T0_NS = 1_700_000_000_000_000_000
G = 9.80665
DEPTH_M = 5.0
BASELINE_M = 0.12
W, H = 32, 24


class _Bag:
    """A ROS 1 (.bag) or ROS 2 (folder, sqlite3 or mcap) bag written message by message."""

    def __init__(self, path, ros: int, storage: str = "sqlite3"):
        from rosbags.typesys import Stores, get_typestore
        self.ros = ros
        self.ts = get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)
        if ros == 1:
            from rosbags.rosbag1 import Writer
            self.writer = Writer(path)
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer
            self.writer = Writer(path, version=9, storage_plugin=StoragePlugin[storage.upper()])
        self.writer.open()
        self.connections = {}

    def type(self, name):
        return self.ts.types[name]

    def header(self, t_ns, frame="base_link"):
        stamp = self.type("builtin_interfaces/msg/Time")(sec=t_ns // 10**9, nanosec=t_ns % 10**9)
        kw = {"seq": 0} if self.ros == 1 else {}
        return self.type("std_msgs/msg/Header")(stamp=stamp, frame_id=frame, **kw)

    def write(self, topic, msg, t_ns):
        if topic not in self.connections:
            self.connections[topic] = self.writer.add_connection(topic, msg.__msgtype__, typestore=self.ts)
        raw = self.ts.serialize_ros1(msg, msg.__msgtype__) if self.ros == 1 else \
            self.ts.serialize_cdr(msg, msg.__msgtype__)
        self.writer.write(self.connections[topic], t_ns, raw)

    def close(self):
        self.writer.close()


def _vector(bag, x, y, z):
    return bag.type("geometry_msgs/msg/Vector3")(x=x, y=y, z=z)


def _imu(bag, t_ns, yaw_enu_rad):
    q = bag.type("geometry_msgs/msg/Quaternion")(x=0.0, y=0.0, z=math.sin(yaw_enu_rad / 2), w=math.cos(yaw_enu_rad / 2))
    return bag.type("sensor_msgs/msg/Imu")(
        header=bag.header(t_ns), orientation=q, orientation_covariance=np.zeros(9),
        angular_velocity=_vector(bag, 0.01, 0.02, 0.03), angular_velocity_covariance=np.zeros(9),
        linear_acceleration=_vector(bag, 0.1, 0.2, G), linear_acceleration_covariance=np.zeros(9))


def _fix(bag, t_ns, status, lat, lon):
    nav_status = bag.type("sensor_msgs/msg/NavSatStatus")(status=status, service=1)
    return bag.type("sensor_msgs/msg/NavSatFix")(
        header=bag.header(t_ns, "gps"), status=nav_status, latitude=lat, longitude=lon, altitude=2.0,
        position_covariance=np.zeros(9), position_covariance_type=0)


def _image(bag, t_ns, k, encoding):
    """A W x H image whose first pixel encodes the frame number k; rgb8 has red (255, 0, 0) at (0, 1)."""
    channels = 3 if encoding == "rgb8" else 1
    pixels = np.full((H, W, channels), 40, np.uint8)
    pixels[0, 0] = k
    if channels == 3:
        pixels[0, 1] = (255, 0, 0)
    return bag.type("sensor_msgs/msg/Image")(header=bag.header(t_ns, "camera"), height=H, width=W, encoding=encoding,
                                             is_bigendian=0, step=W * channels, data=pixels.ravel())


def _camera_info(bag, t_ns, tx_px):
    roi = bag.type("sensor_msgs/msg/RegionOfInterest")(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    k = np.array([40.0, 0, 16, 0, 40, 12, 0, 0, 1])
    p = np.array([40.0, 0, 16, tx_px, 0, 40, 12, 0, 0, 0, 1, 0])
    arrays = dict(zip("DKRP" if bag.ros == 1 else "dkrp", (np.zeros(5), k, np.eye(3).ravel(), p)))
    return bag.type("sensor_msgs/msg/CameraInfo")(header=bag.header(t_ns, "camera"), height=H, width=W,
                                                  distortion_model="plumb_bob", binning_x=0, binning_y=0, roi=roi,
                                                  **arrays)


def write_bag(path, ros=2, storage="sqlite3"):
    """2 s of a vehicle 5 m deep, yawing 30 deg left of east in ENU (heading 60 deg): IMU 50 Hz, pressure 10 Hz,
    GPS 5 Hz (its first fix without fix), magnetometer 10 Hz, stereo 5 Hz (the right camera 1 ms late, and one
    extra right image far from any left one), camera_info of both."""
    bag = _Bag(path, ros, storage)
    for i in range(100):
        t = T0_NS + i * 20_000_000
        bag.write("/imu/data", _imu(bag, t, math.radians(30)), t + 1_000_000)
        if i % 5 == 0:
            p = 101325.0 + 1025.0 * G * DEPTH_M
            bag.write("/pressure", bag.type("sensor_msgs/msg/FluidPressure")(header=bag.header(t), fluid_pressure=p,
                                                                             variance=0.0), t)
            bag.write("/mag", bag.type("sensor_msgs/msg/MagneticField")(
                header=bag.header(t), magnetic_field=_vector(bag, 2e-5, 1e-5, -4e-5), magnetic_field_covariance=np.zeros(9)), t)
        if i % 10 == 0:
            bag.write("/fix", _fix(bag, t, -1 if i == 0 else 0, 43.69 + i * 1e-6, 7.29), t)
            k = i // 10
            bag.write("/stereo/left/image_raw", _image(bag, t, k, "mono8"), t)
            bag.write("/stereo/right/image_raw", _image(bag, t + 1_000_000, k, "rgb8"), t + 1_000_000)
        if i == 0:
            bag.write("/stereo/left/camera_info", _camera_info(bag, t, 0.0), t)
            bag.write("/stereo/right/camera_info", _camera_info(bag, t, -40.0 * BASELINE_M), t)
    t_extra = T0_NS + 1_950_000_000
    bag.write("/stereo/right/image_raw", _image(bag, t_extra, 99, "rgb8"), t_extra)
    bag.close()
    return path


@pytest.fixture(scope="module", params=[(1, "bag"), (2, "sqlite3"), (2, "mcap")], ids=["ros1", "ros2-db3", "ros2-mcap"])
def imported(request, tmp_path_factory):
    ros, storage = request.param
    root = tmp_path_factory.mktemp(f"ros{ros}{storage}")
    bag = write_bag(root / ("test.bag" if ros == 1 else "bag"), ros, storage)
    out = root / "dive"
    assert main(["import", "rosbag", str(bag), "--out", str(out)]) == 0
    return out


def test_imu_is_turned_from_flu_to_frd(imported):
    imu = read_imu_csv(imported / "nav/imu.csv")
    assert len(imu) == 100
    assert imu.accel_m_s2[0] == pytest.approx([0.1, -0.2, -G])            # at rest az = -g in FRD
    assert imu.gyro_rad_s[0] == pytest.approx([0.01, -0.02, -0.03])
    assert imu.t_s[0] == pytest.approx(T0_NS * 1e-9, abs=1e-6)             # header stamp, not receive time
    att = read_attitude_csv(imported / "nav/attitude.csv")
    assert att.rpy_deg[0] == pytest.approx([0.0, 0.0, 60.0], abs=1e-6)    # 30 deg left of east = heading 60


def test_pressure_becomes_depth_and_fixes_gga(imported):
    depth = read_depth_csv(imported / "nav/depth.csv")
    assert len(depth) == 20 and depth.depth_m == pytest.approx(DEPTH_M, abs=1e-4)
    gps = read_gps_nmea(imported / "nav/gps.nmea")
    assert len(gps.fixes) == 9 and gps.stats.skipped == 0                 # the no-fix message left out
    assert gps.fixes[0].lat_deg == pytest.approx(43.69 + 10e-6, abs=1e-8) and gps.fixes[0].valid
    info = Dive(imported).info
    assert info.origin_lat_lon == pytest.approx((43.69 + 10e-6, 7.29))
    mag = read_mag_csv(imported / "nav/mag.csv")
    assert mag.field[0] == pytest.approx([20.0, -10.0, 40.0])               # T -> µT, FLU -> FRD
    manifest = json.loads((imported / "manifest.json").read_text())
    assert manifest["skipped"] == {"gps_no_fix": 1, "right_image_unpaired": 1}


def test_images_are_paired_by_stamp_with_their_calibration(imported):
    pairs = PairReader(imported / "stereo")
    assert len(pairs) == 10
    r = pairs.records[3]
    assert r.t_left_s == pytest.approx(T0_NS * 1e-9 + 0.6, abs=1e-6)
    assert r.t_right_s - r.t_left_s == pytest.approx(0.001, abs=1e-6)
    left, right = pairs.load(3)
    assert left.shape == (H, W) and left[0, 0] == 3 and right[0, 0, 0] == 3
    assert right[0, 1].tolist() == [0, 0, 255]                             # rgb8 stored as BGR
    calib = load_calibration(imported / "calibration.yaml")
    assert calib.baseline == pytest.approx(BASELINE_M)
    assert calib.T[0] == pytest.approx(-BASELINE_M)                          # right camera on the left's +x
    assert {"stereo", "imu", "depth", "gps", "mag", "attitude"} <= set(Dive(imported).info.sensors)


def test_compressed_cameras_are_found_by_name_and_decoded(tmp_path, capsys):
    bag = _Bag(tmp_path / "bag", 2, "mcap")
    for k in range(3):
        t = T0_NS + k * 100_000_000
        for side, offset in (("left", 0), ("right", 3_000_000)):
            pixels = np.full((H, W, 3), (10 * k, 20, 200 if side == "left" else 100), np.uint8)
            data = np.frombuffer(cv2.imencode(".png", pixels)[1].tobytes(), np.uint8)
            msg = bag.type("sensor_msgs/msg/CompressedImage")(header=bag.header(t + offset), format="png", data=data)
            bag.write(f"/cam_{side}/image/compressed", msg, t + offset)
    bag.close()
    out = tmp_path / "dive"
    assert main(["import", "rosbag", str(tmp_path / "bag"), "--out", str(out), "--pair-tolerance-s", "0.002"]) == 1
    assert "no sample to import: stereo: /cam_left/image/compressed and /cam_right/image/compressed; stereo: 0 pairs " \
           "of 3 left and 3 right images within 0.002 s" in capsys.readouterr().err
    assert main(["import", "rosbag", str(tmp_path / "bag"), "--out", str(out), "--pair-tolerance-s", "0.004"]) == 0
    pairs = PairReader(out / "stereo")
    left, right = pairs.load(2)
    assert len(pairs) == 3 and left[0, 0].tolist() == [20, 20, 200] and right[0, 0].tolist() == [20, 20, 100]
    assert not (out / "calibration.yaml").exists()


def test_stamps_pair_only_as_each_others_nearest_within_the_tolerance():
    left, right = [0, 100, 200, 300], [101, 103, 260, 299]
    assert match_stamps(left, right, 5) == [(1, 0), (3, 3)]                 # 103 is not 100's nearest, 260 too far


def test_a_bag_without_usable_topics_names_what_it_has(tmp_path):
    bag = _Bag(tmp_path / "chat.bag", 1)
    bag.write("/chatter", bag.type("std_msgs/msg/String")(data="hello"), T0_NS)
    bag.close()
    with pytest.raises(LogImportError, match=r"no topic a dive stream reads.*/chatter \(std_msgs/msg/String, 1\)"):
        read_rosbag(tmp_path / "chat.bag", 1025.0)


def test_topic_overrides_are_checked(tmp_path, capsys):
    bag = write_bag(tmp_path / "b.bag", ros=1)
    with pytest.raises(ConfigError, match="--topic imu=/fix: carries sensor_msgs/msg/NavSatFix"):
        read_rosbag(bag, 1025.0, topics=[("imu", "/fix")])
    with pytest.raises(ConfigError, match="--left-topic /nope: not an image topic"):
        read_rosbag(bag, 1025.0, left_topic="/nope", right_topic="/stereo/right/image_raw")
    assert main(["import", "tlog", str(bag), "--out", str(tmp_path / "d"), "--left-topic", "/x"]) == 1
    assert "--left-topic: an option of `visnav import rosbag`" in capsys.readouterr().err


# --- the Water Linked A50 bags of ../shared/data ----------------------------------------------------------------

def _json_records(bag):
    from rosbags.highlevel import AnyReader
    with AnyReader([bag]) as r:
        connections = [c for c in r.connections if c.topic == "/dvl/json_data"]
        return [(t * 1e-9, r.deserialize(raw, c.msgtype).data) for c, t, raw in r.messages(connections=connections)]


def test_a50_bag_json_reports_are_written_as_received(shared_data, tmp_path):
    bag = shared_data / "dvl/a50_rosbag/dvl.bag"
    out = tmp_path / "dive"
    assert main(["import", "rosbag", str(bag), "--out", str(out)]) == 0
    records = _json_records(bag)
    lines = [json.loads(x) for x in (out / "nav/dvl.jsonl").read_text().splitlines()]
    assert len(lines) == len(records) == 1423
    assert [m.pop("host_time_s") for m in lines] == pytest.approx([t for t, _ in records], abs=1e-6)
    assert lines == [json.loads(text) for _, text in records]
    dvl = read_dvl_jsonl(out / "nav/dvl.jsonl")
    assert dvl.valid.sum() == 1295 and dvl.stats.skipped == 0
    # the A50's clock was never set: the reader times the reports by their receive times, and says so
    assert dvl.t_s == pytest.approx([t for t, _ in records], abs=1e-6)
    assert any(n.startswith("time_of_validity -10397") for n in dvl.stats.notes)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["samples"]["dvl"] == 1423 and any("also /dvl/data" in n for n in manifest["notes"])
    assert any("clock (time_of_validity) is 103970" in n for n in manifest["notes"])    # the A50's clock unset


def test_a50_driver_message_gives_the_same_velocities(shared_data, tmp_path):
    bag = shared_data / "dvl/a50_rosbag/dvl_circle.bag"
    json_out, msg_out = tmp_path / "json", tmp_path / "msg"
    assert main(["import", "rosbag", str(bag), "--out", str(json_out)]) == 0
    assert main(["import", "rosbag", str(bag), "--out", str(msg_out), "--topic", "dvl=/dvl/data"]) == 0
    a, b = read_dvl_jsonl(json_out / "nav/dvl.jsonl"), read_dvl_jsonl(msg_out / "nav/dvl.jsonl")
    assert len(a.velocity) == len(b.velocity) == 378 and b.valid.sum() == a.valid.sum() == 303
    assert np.array_equal(np.isnan(a.velocity_m_s), np.isnan(b.velocity_m_s))
    assert np.nanmax(np.abs(a.velocity_m_s - b.velocity_m_s)) < 1e-9
    assert np.nanmax(np.abs(a.altitude_m - b.altitude_m)) < 1e-9
