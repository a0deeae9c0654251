"""The MATLAB pool-run format of SONIA's AUV (``../shared/data/nav/sonia_pool_2016-03-05_square``).

Four MATLAB v5 files, one matrix each, rows = channels, one column per sample, row 0 = Unix time (s):
``DATA_IMU`` (t, ax, ay, az m/s^2, gx, gy, gz rad/s), ``DATA_DVL`` (t, vx, vy, vz m/s),
``DATA_BARO`` (t, absolute pressure Pa), ``DATA_MAG`` (t, mx, my, mz, gauss).

Frames, as SONIA's own INS set-up (``SUB/Navigation/INS/lib/init_INS_V1.m`` of sonia-auv/matlab)
uses them: the IMU and magnetometer channels are in a frame turned 180 degrees about x from the body
(ROS-style x forward, y left, z up: az is about +9.6 at rest), so y and z are negated here to give
body FRD, the dive format's convention (az about -9.8 at rest). The DVL velocities are in the DVL
frame, yawed 45 degrees from the body (``heading_shift_DVL = -45 deg``: v_body = Rz(+45 deg) v_dvl),
0.15 m below the IMU; the pressure sensor is 0.10 m to the left of and 0.5 m above the IMU. The body
origin is the IMU. `MOUNTS` holds these as (position_m, rotation_rpy_deg) for dive.toml-style mounts.
Pressure becomes depth with fresh water (1000 kg/m^3) and 101325 Pa at the surface.

A DVL column with NaN is kept as an invalid report (no velocity; counted as ``nan_field``); sample
positions in the StreamStats are the 1-based column numbers (byte offset -1).
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from stereo_rig.core.errors import decoding
from stereo_rig.dive import depth as depth_mod
from stereo_rig.dive import imu as imu_mod
from stereo_rig.dive import mag as mag_mod
from stereo_rig.dive.csv_table import CsvStream
from stereo_rig.dive.dvl import DvlLog, DvlReport
from stereo_rig.dive.mag import MagSamples
from stereo_rig.dive.stream_stats import DeviceDataError, StreamStats, increasing

MAT5_HEADER = b"MATLAB 5.0 MAT-file"      # the text that starts a MATLAB 5 (and 7) file
FLU_TO_FRD = np.array([1.0, -1.0, -1.0])
MOUNTS = {"imu": ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
          "dvl": ((0.0, 0.0, 0.15), (0.0, 0.0, 45.0)),
          "depth": ((0.0, -0.10, -0.5), (0.0, 0.0, 0.0)),
          "mag": ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))}


@dataclasses.dataclass(eq=False)
class PoolRun:
    """The four streams of a pool run, in the units and frames of the dive format."""

    imu: imu_mod.ImuSamples
    dvl: DvlLog
    depth: depth_mod.DepthSamples
    mag: MagSamples
    mounts: dict


def read_mat_matrix(path, rows: int) -> np.ndarray:
    """The one matrix of a MATLAB 5 file, (rows, N) float; DeviceDataError when absent, damaged or misshaped."""
    from scipy.io import loadmat

    if not Path(path).is_file():
        raise DeviceDataError(f"{path}: no such MATLAB file")
    with open(path, "rb") as f:
        head = f.read(len(MAT5_HEADER))
    if head != MAT5_HEADER:     # a v4 file has no header to check: a damaged one may claim gigabytes of matrix
        raise DeviceDataError(f"{path}: not a MATLAB 5 file (it starts with {head[:20]!r}, not {MAT5_HEADER!r})")
    with decoding(DeviceDataError, path, "MATLAB file of one numeric matrix"):
        data = loadmat(str(path))
        names = [k for k in data if not k.startswith("__")]
        if len(names) != 1:
            raise DeviceDataError(f"{path}: expected one matrix, found {names}")
        m = np.asarray(data[names[0]], dtype=float)
    if m.ndim != 2 or m.shape[0] != rows:
        raise DeviceDataError(f"{path}: matrix {names[0]} is {m.shape}, expected {rows} rows")
    return m


def _checked(path: Path, m: np.ndarray, headers, check=None) -> CsvStream:
    stream = CsvStream(str(path), (headers,), check, headers, whole_file=True)
    for j in range(m.shape[1]):
        stream.add_values(m[:, j].tolist(), j + 1)
    stream.settle()
    return stream


def _dvl(path: Path) -> DvlLog:
    m = read_mat_matrix(path, 4)
    stats = StreamStats(str(path))
    reports = []
    for j, in_order in enumerate(increasing(m[0].tolist())):
        t, v = m[0, j], m[1:, j]
        if not in_order:
            stats.skip("time_not_increasing" if math.isfinite(t) else "nan_field", j + 1, -1,
                       f"t={t}: out of time order with the samples around it")
            continue
        valid = bool(np.all(np.isfinite(v)))
        if not valid:
            stats.skip("nan_field", j + 1, -1, "velocity NaN: kept as an invalid report")
        reports.append(DvlReport(t, v.copy() if valid else np.full(3, math.nan), valid, math.nan, math.nan, None, (),
                                 0, math.nan, "host", "bottom", j + 1, -1))
        stats.kept += 1
    return DvlLog(reports, [], [], stats)


def read_pool_run(folder) -> PoolRun:
    """IMU, DVL, depth and magnetometer of a pool-run folder, mapped to body FRD (see the module text)."""
    folder = Path(folder)
    imu_m = read_mat_matrix(folder / "DATA_IMU.mat", 7)
    imu_m[[2, 3, 5, 6]] *= -1.0
    imu = imu_mod.samples_from_stream(_checked(folder / "DATA_IMU.mat", imu_m, imu_mod.COLUMNS, imu_mod.imu_check()))
    mag_m = read_mat_matrix(folder / "DATA_MAG.mat", 4)
    mag_m[[2, 3]] *= -1.0
    mag_stream = _checked(folder / "DATA_MAG.mat", mag_m, mag_mod.COLUMNS)
    mag = MagSamples(*mag_stream.arrays(), mag_stream.stats)
    baro = _checked(folder / "DATA_BARO.mat", read_mat_matrix(folder / "DATA_BARO.mat", 2),
                    depth_mod.PRESSURE_COLUMNS, depth_mod.depth_row_check)
    t, p = baro.arrays()
    depth = depth_mod.DepthSamples(t, depth_mod.pressure_to_depth_m(p[:, 0], depth_mod.FRESH_WATER_KG_M3), p[:, 0],
                                   baro.stats)
    return PoolRun(imu, _dvl(folder / "DATA_DVL.mat"), depth, mag, dict(MOUNTS))
