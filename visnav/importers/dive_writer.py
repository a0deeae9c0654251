"""The streams an importer took from a log, and their writing as a dive folder (docs/dive-format.md).

Every importer fills one `ImportedStreams` (times in Unix seconds, the dive format's units and frames) and calls
`write_dive`. Each file goes through the dive format's own writer (atomic); `manifest.json` (source, counts,
rates, notes and skipped records) is written last, under the completion rule of stereo_rig/dive/manifest.py. Only streams with samples get a file and a `[sensors.NAME]` table.
"""
from __future__ import annotations

import logging
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from stereo_rig.core.errors import VisnavError
from stereo_rig.core.files import FolderLock
from stereo_rig.dive.manifest import clear_interrupted, partial_writer, write_manifest, writing_dive
from stereo_rig.core.trajectory import Trajectory, write_tum
from stereo_rig.calibration import StereoCalibration, write_calibration_yaml
from stereo_rig.dive import attitude, depth, dvl, gps, imu, info, mag
from stereo_rig.dive.dvl import velocity_message
from stereo_rig.dive.imu import STRAPDOWN_MIN_RATE_HZ
from stereo_rig.dive.pairs import PairWriter

log = logging.getLogger(__name__)
REFERENCE = "reference/autopilot.tum"
FOM_AT_ZERO_CONFIDENCE_M_S = 0.4


class LogImportError(VisnavError):
    """A log that cannot be imported: unknown type or version, or without the streams a dive needs."""


@dataclass
class Series:
    """Samples of one stream as lists while a log is read: times (Unix s) and rows of values."""
    t_s: list = field(default_factory=list)
    rows: list = field(default_factory=list)

    def add(self, t_s: float, *values) -> None:
        self.t_s.append(float(t_s))
        self.rows.append([float(v) for v in values])

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(t_s (N,), values (N, K)); K is 1 while empty."""
        width = len(self.rows[0]) if self.rows else 1
        return np.asarray(self.t_s, float), np.asarray(self.rows, float).reshape(len(self.t_s), width)

    def __len__(self) -> int:
        return len(self.t_s)

    def rate_hz(self) -> float:
        """The median sample rate (Hz), NaN with fewer than two samples."""
        dt = np.diff(np.asarray(self.t_s, float))
        dt = dt[dt > 0]
        return float(1.0 / np.median(dt)) if len(dt) else math.nan


class PairSource(Protocol):
    """Stereo pairs read while they are written (a log's images never all in memory): their count, the first
    pair's time (Unix s), and (left, right, t_left_s, t_right_s) per pair in time order when iterated."""

    def __len__(self) -> int: ...

    def __iter__(self) -> Iterator[tuple[np.ndarray, np.ndarray, float, float]]: ...

    @property
    def start_time_s(self) -> float: ...


@dataclass
class ImportedStreams:
    """What a log gave: IMU (ax..az m/s^2 specific force, gx..gz rad/s, body FRD), depth (m, down), attitude
    (roll, pitch, yaw deg), magnetometer (body FRD, the log's unit), GPS fixes (GGA sentences), DVL velocity
    reports (A50 JSON dicts with host_time_s), the autopilot's own pose estimate (`reference`, local NED), stereo
    `pairs` and their `calibration`, and notes for the manifest. `start_time_source` says where the Unix times
    come from."""
    source: Path
    kind: str
    start_time_source: str
    water_density_kg_m3: float
    imu: Series = field(default_factory=Series)
    depth: Series = field(default_factory=Series)
    attitude: Series = field(default_factory=Series)
    mag: Series = field(default_factory=Series)
    gps: list = field(default_factory=list)           # (t_s, GGA sentence)
    dvl: list = field(default_factory=list)           # velocity_message dicts with host_time_s
    reference: Trajectory | None = None
    pairs: PairSource | None = None
    calibration: StereoCalibration | None = None
    origin_lat_lon: tuple[float, float] | None = None
    skipped: dict = field(default_factory=dict)       # reason -> count
    notes: list = field(default_factory=list)

    def skip(self, reason: str) -> None:
        self.skipped[reason] = self.skipped.get(reason, 0) + 1

    def start_time_s(self) -> float:
        starts = [s.t_s[0] for s in (self.imu, self.depth, self.attitude, self.mag) if len(s)]
        starts += [t for t, _ in self.gps[:1]] + [m["host_time_s"] for m in self.dvl[:1]]
        starts += [self.pairs.start_time_s] if self.pairs is not None and len(self.pairs) else []
        if not starts:
            raise LogImportError(f"{self.source}: no IMU, depth, attitude, magnetometer, GPS, DVL or stereo record: "
                               f"nothing to import from this {self.kind} log")
        return min(starts)


def add_delta_report(s: ImportedStreams, t_s: float, dt_s: float, delta_m, confidence_pct: float,
                     altitude_m: float, derived: str) -> None:
    """A DVL position delta (m, body frame, over dt_s) as a velocity report of `s` at t_s, marked `derived`; its
    fom from the Water Linked extension's confidence scale (confidence = 100 (1 - fom / 0.4)). No covariance is
    given, so the filter's configured DVL sigma applies. A delta without a positive dt is skipped and counted."""
    values = [dt_s, confidence_pct, *delta_m]
    if not (dt_s > 0 and all(math.isfinite(v) for v in values)):
        s.skip("dvl_bad_delta")
        return
    fom = FOM_AT_ZERO_CONFIDENCE_M_S * (1.0 - min(max(confidence_pct, 0.0), 100.0) / 100.0)
    m = velocity_message(t_s, np.asarray(delta_m, float) / dt_s, confidence_pct > 0, altitude_m, fom,
                         since_last_s=dt_s)
    m.pop("covariance")
    s.dvl.append({**m, "host_time_s": t_s, "derived": derived})


def latest(t_s: np.ndarray, values: np.ndarray, t: float, max_age_s: float = 1.0) -> float:
    """The last of `values` at or before `t` (times `t_s` sorted), NaN when none is younger than max_age_s."""
    k = np.searchsorted(t_s, t, side="right") - 1
    return float(values[k]) if k >= 0 and t - t_s[k] <= max_age_s else math.nan


def _sorted(series: Series) -> tuple[np.ndarray, np.ndarray]:
    """The samples in time order (a log's records of one stream can interleave across its blocks)."""
    t, v = series.arrays()
    order = np.argsort(t, kind="stable")
    return t[order], v[order]


def _write_streams(out: Path, s: ImportedStreams) -> dict[str, info.Mount]:
    """Every stream with samples into its file; the mounts (identity: the autopilot's body frame) of those."""
    sensors = {}
    if len(s.imu):
        t, v = _sorted(s.imu)
        imu.write_imu_csv(out / info.IMU, t, v[:, :3], v[:, 3:])
        sensors["imu"] = info.Mount()
    if len(s.depth):
        t, v = _sorted(s.depth)
        depth.write_depth_csv(out / info.DEPTH, t, v[:, 0])
        sensors["depth"] = info.Mount()
    if len(s.attitude):
        t, v = _sorted(s.attitude)
        attitude.write_attitude_csv(out / info.ATTITUDE, t, v)
        sensors["attitude"] = info.Mount()
    if len(s.mag):
        t, v = _sorted(s.mag)
        mag.write_mag_csv(out / info.MAG, t, v)
        sensors["mag"] = info.Mount()
    if s.gps:
        gps.write_gps_nmea(out / info.GPS, sorted(s.gps, key=lambda x: x[0]))
        sensors["gps"] = info.Mount()
    if s.dvl:
        dvl.write_dvl_jsonl(out / info.DVL, sorted(s.dvl, key=lambda m: m["host_time_s"]))
        sensors["dvl"] = info.Mount()
    if s.reference is not None and len(s.reference):
        write_tum(out / REFERENCE, s.reference, source=f"visnav import: {s.kind} {s.source.name}, the autopilot's "
                                                       "own pose estimate (a reference, not truth)")
    if s.pairs is not None and len(s.pairs):
        _write_pairs(out, s.pairs)
        sensors["stereo"] = info.Mount()
    if s.calibration is not None:
        write_calibration_yaml(s.calibration, out / info.CALIBRATION)
    return sensors


def _write_pairs(out: Path, pairs: PairSource) -> None:
    """The pairs into the dive's stereo/ (each pair atomic, frames.csv with exposure 0: not recorded)."""
    log.info(f"{out / info.STEREO}: writing {len(pairs)} stereo pairs")
    with PairWriter(out / info.STEREO) as writer:
        for left, right, t_left_s, t_right_s in pairs:
            writer.write(left, right, t_left_s, t_right_s, 0.0)


def _rates(s: ImportedStreams) -> dict:
    counts = {"imu": len(s.imu), "depth": len(s.depth), "attitude": len(s.attitude), "mag": len(s.mag),
              "gps": len(s.gps), "dvl": len(s.dvl), "pairs": len(s.pairs) if s.pairs is not None else 0}
    rates = {name: round(series.rate_hz(), 3) for name, series in
             (("imu", s.imu), ("depth", s.depth), ("attitude", s.attitude), ("mag", s.mag)) if len(series) > 1}
    return {"samples": counts, "rate_hz": {k: v for k, v in rates.items() if math.isfinite(v)}}


def slow_imu_note(s: ImportedStreams) -> str | None:
    """A note when the IMU is too slow for strapdown integration (what navigation does instead)."""
    rate = s.imu.rate_hz()
    if len(s.imu) < 2 or rate >= STRAPDOWN_MIN_RATE_HZ:
        return None
    return (f"IMU at {rate:.1f} Hz, below the {STRAPDOWN_MIN_RATE_HZ:.0f} Hz strapdown needs: navigation of this dive "
            "uses the autopilot's attitude (nav/attitude.csv), depth and velocity reports instead")


def write_dive(out: str | Path, s: ImportedStreams) -> dict:
    """Write the dive folder `out` from `s` (refusing a folder that already holds a complete dive; an import that
    was interrupted is written again); the manifest dict."""
    out = Path(out)
    if (out / "dive.toml").exists() and partial_writer(out) is None:
        raise LogImportError(f"{out}: already holds a dive (dive.toml): give an empty or new folder")
    writer = f"visnav import {s.kind}"
    out.mkdir(parents=True, exist_ok=True)
    with FolderLock(out):
        interrupted = clear_interrupted(out)
        if interrupted:
            log.warning(f"{out}: an interrupted import ({interrupted}): writing it again from the start")
        return _write_all(out, s, writer)


def _write_all(out: Path, s: ImportedStreams, writer: str) -> dict:
    """Every stream, dive.toml and, last, the manifest into the marked folder `out`; the manifest dict."""
    with writing_dive(out, writer):
        note = slow_imu_note(s)
        if note:
            s.notes.append(note)
            log.warning(note)
        start = s.start_time_s()
        sensors = _write_streams(out, s)
        info.write_dive_info(out, info.DiveInfo(
            name=out.resolve().name, start_time_s=start, water_density_kg_m3=s.water_density_kg_m3,
            start_time_source=s.start_time_source, origin_lat_lon=s.origin_lat_lon, sensors=sensors))
        manifest = {"source": str(s.source), "start_time_s": start,
                    "start_time_source": s.start_time_source, "water_density_kg_m3": s.water_density_kg_m3,
                    **_rates(s), "dvl_derived": any(m.get("derived") for m in s.dvl),
                    "reference": REFERENCE if s.reference is not None and len(s.reference) else None,
                    "calibration": info.CALIBRATION if s.calibration is not None else None,
                    "skipped": dict(sorted(s.skipped.items())), "notes": s.notes}
        write_manifest(out, writer, manifest)
    return manifest
