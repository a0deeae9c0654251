"""Test helpers: a StereoCalibration written in the layouts other tools use (Kalibr camchain, ROS camera_info
as camera_calibration_parsers and `rostopic echo` / `ros2 topic echo` write it, OpenCV's stereo_calib sample's
intrinsics.yml + extrinsics.yml), to read back with load_calibration."""
from pathlib import Path

import cv2
import numpy as np
import yaml


def kalibr_doc(calib, distortion_model="radtan"):
    """The camchain document of `calib` (its D's first four coefficients as radtan k1 k2 r1 r2)."""
    def cam(K, D, topic):
        return {"cam_overlaps": [1 - int(topic[-1])], "camera_model": "pinhole",
                "distortion_coeffs": [float(v) for v in D[:4]], "distortion_model": distortion_model,
                "intrinsics": [float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])],
                "resolution": list(calib.image_size), "rostopic": f"/stereo/{topic}"}
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = calib.R, calib.T
    return {"cam0": cam(calib.K1, calib.D1, "cam0"),
            "cam1": {"T_cn_cnm1": T.tolist(), **cam(calib.K2, calib.D2, "cam1")}}


def write_yaml(path, doc) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(doc, sort_keys=False, default_flow_style=None))
    return path


def camera_info_docs(calib, model="plumb_bob"):
    """The two camera_info documents (camera_calibration_parsers layout) of a rectified `calib`."""
    def block(a):
        a = np.asarray(a, float)
        a = a.reshape(1, -1) if a.ndim == 1 else a
        return {"rows": a.shape[0], "cols": a.shape[1], "data": a.ravel().tolist()}
    return [{"image_width": calib.image_size[0], "image_height": calib.image_size[1], "camera_name": f"stereo/{side}",
             "camera_matrix": block(K), "distortion_model": model, "distortion_coefficients": block(D),
             "rectification_matrix": block(R), "projection_matrix": block(P)}
            for side, K, D, R, P in (("left", calib.K1, calib.D1, calib.R1, calib.P1),
                                     ("right", calib.K2, calib.D2, calib.R2, calib.P2))]


def write_ros_pair(calib, folder, names=("left.yaml", "right.yaml"), layout="parsers"):
    """`calib` (rectified) as two camera_info files in `layout`: "parsers", "ros1" (rostopic echo) or "ros2"."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, doc in zip(names, camera_info_docs(calib)):
        path = folder / name
        if layout == "parsers":
            write_yaml(path, doc)
        else:
            path.write_text(echo_text(doc, layout))
        paths.append(path)
    return paths


def echo_text(doc, layout):
    """A camera_info message as `rostopic echo` (ros1: upper-case flow lists, trailing ---) or `ros2 topic echo`
    (ros2: lower-case keys, block lists) prints it."""
    arrays = {k: doc[n]["data"] for k, n in (("D", "distortion_coefficients"), ("K", "camera_matrix"),
                                              ("R", "rectification_matrix"), ("P", "projection_matrix"))}
    if layout == "ros1":
        lists = "".join(f"{k}: [{', '.join(repr(v) for v in vs)}]\n" for k, vs in arrays.items())
        return (f"header: \n  seq: 12\n  stamp: \n    secs: 1700000000\n    nsecs: 500\n  frame_id: \"cam\"\n"
                f"height: {doc['image_height']}\nwidth: {doc['image_width']}\n"
                f"distortion_model: \"{doc['distortion_model']}\"\n{lists}binning_x: 0\nbinning_y: 0\n"
                "roi: \n  x_offset: 0\n  y_offset: 0\n  height: 0\n  width: 0\n  do_rectify: False\n---\n")
    lists = "".join(f"{k.lower()}:\n" + "".join(f"- {v!r}\n" for v in vs) for k, vs in arrays.items())
    return (f"header:\n  stamp:\n    sec: 1700000000\n    nanosec: 500\n  frame_id: cam\n"
            f"height: {doc['image_height']}\nwidth: {doc['image_width']}\ndistortion_model: {doc['distortion_model']}\n"
            f"{lists}binning_x: 0\nbinning_y: 0\nroi:\n  x_offset: 0\n  y_offset: 0\n  height: 0\n  width: 0\n"
            "  do_rectify: false\n---\n")


def write_opencv_two_files(calib, folder, suffix=".yml"):
    """intrinsics.yml (M1, D1, M2, D2) and extrinsics.yml (R, T, R1, R2, P1, P2, Q) as OpenCV's stereo_calib
    sample writes them (no image size); `calib` rectified."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    groups = {"intrinsics": (("M1", calib.K1), ("D1", calib.D1.reshape(1, -1)), ("M2", calib.K2),
                             ("D2", calib.D2.reshape(1, -1))),
              "extrinsics": (("R", calib.R), ("T", calib.T.reshape(3, 1)), ("R1", calib.R1), ("R2", calib.R2),
                             ("P1", calib.P1), ("P2", calib.P2), ("Q", calib.Q))}
    paths = []
    for name, items in groups.items():
        fs = cv2.FileStorage(str(folder / f"{name}{suffix}"), cv2.FILE_STORAGE_WRITE)
        for key, value in items:
            fs.write(key, np.asarray(value, np.float64))
        fs.release()
        paths.append(folder / f"{name}{suffix}")
    return paths
