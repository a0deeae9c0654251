"""Synchronised stereo capture into a dive folder's `stereo/` (the acquisition loop of the rig paper).

One thread per camera waits for a trigger and grabs; the main loop fires the trigger source, assembles the
two frames of the same trigger, checks that their times agree within a tolerance, and writes the pair
atomically (stereo_rig/dive/pairs.py). A pair further apart than the tolerance goes to `stereo/unsynced.csv`,
never into frames.csv. A camera that stops answering is reopened every `reopen_after_s` while the other
keeps running; its lost pairs are counted. Every `exposure_every` pairs both cameras get one new common
exposure (stereo_rig/exposure.py).
"""
from __future__ import annotations

import queue
import threading
import time
from dataclasses import asdict, dataclass, field as dc_field
from pathlib import Path

from stereo_rig.cameras import CameraError, Frame
from stereo_rig.core.config import field
from stereo_rig.core.files import write_text_atomic
from stereo_rig.dive.pairs import PairWriter
from stereo_rig.exposure import ExposureSetting, auto_exposure
from stereo_rig.trigger import Trigger

UNSYNCED_HEADER = "seq,t_left_s,t_right_s,reason"


@dataclass(frozen=True)
class CaptureConfig:
    """TOML section [capture] (configs/capture.toml)."""

    rate_hz: float = field(5.0, lambda v: v > 0, "pairs per second, > 0")
    tolerance_s: float = field(0.002, lambda v: v > 0, "largest left-right time difference of a pair, > 0")
    exposure_s: float = field(0.005, lambda v: 0 < v < 1, "initial exposure, 0..1 s")
    gain_db: float = field(0.0, lambda v: v >= 0, "initial gain, >= 0 dB")
    exposure_every: int = field(5, lambda v: v >= 1, "pairs between exposure updates, >= 1")
    target_brightness: float = field(0.45, lambda v: 0 < v < 1, "mean image level wanted, 0..1")
    max_exposure_s: float = field(0.02, lambda v: 0 < v < 1, "longest exposure (motion blur), 0..1 s")
    grab_timeout_s: float = field(1.0, lambda v: v > 0, "wait for a camera's frame, > 0 s")
    reopen_after_s: float = field(1.0, lambda v: v >= 0, "wait before reopening a lost camera, >= 0 s")


def max_frame_rate_hz(preparation_s: float, exposure_s: float, transfer_s: float) -> float:
    """Highest pair rate of a triggered rig: 1 / (T_preparation + T_exposure + max(T_transfer))."""
    return 1.0 / (preparation_s + exposure_s + transfer_s)


@dataclass
class CaptureStats:
    """What a capture run did; `timing_s` holds the mean preparation, exposure and slowest transfer."""

    pairs: int = 0
    unsynced: int = 0
    size_mismatch: int = 0
    lost: dict = dc_field(default_factory=lambda: {"left": 0, "right": 0})
    reopened: dict = dc_field(default_factory=lambda: {"left": 0, "right": 0})
    exposure_changes: int = 0
    timing_s: dict = dc_field(default_factory=lambda: {"preparation": 0.0, "exposure": 0.0, "transfer": 0.0})
    max_frame_rate_hz: float = 0.0

    def as_dict(self) -> dict:
        return asdict(self)


class _CameraWorker:
    """A camera's thread: grabs one frame per trigger put in `triggers`, results go to `results`."""

    def __init__(self, side: str, camera, results: queue.Queue):
        self.side, self.camera, self.results = side, camera, results
        self.triggers: queue.Queue = queue.Queue()
        self.online, self.lost_at = True, 0.0
        self.thread = threading.Thread(target=self._run, name=f"camera-{side}", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while (trigger := self.triggers.get()) is not None:
            started = time.perf_counter()
            try:
                frame = self.camera.grab(trigger)
            except CameraError as exc:
                self.results.put((self.side, trigger.seq, exc))
                continue
            # a triggered grab lasts the exposure plus the transfer (and any processing of the back-end)
            frame.transfer_s = max(frame.transfer_s, time.perf_counter() - started - frame.exposure_s)
            self.results.put((self.side, trigger.seq, frame))

    def stop(self) -> None:
        self.triggers.put(None)
        self.thread.join(timeout=5)


class StereoCapture:
    """The capture loop over two cameras and a trigger source, recording into `dive_dir/stereo`."""

    def __init__(self, left, right, trigger, dive_dir, config: CaptureConfig = CaptureConfig(), log=print):
        self.trigger, self.config, self.log = trigger, config, log
        self.stereo_dir = Path(dive_dir) / "stereo"
        self.writer = PairWriter(self.stereo_dir)
        self.setting = ExposureSetting(config.exposure_s, config.gain_db)
        self._results: queue.Queue = queue.Queue()
        self.workers = {side: _CameraWorker(side, cam, self._results) for side, cam in (("left", left), ("right", right))}
        self.stats = CaptureStats()
        self._unsynced = self.stereo_dir / "unsynced.csv"
        if not self._unsynced.is_file():
            write_text_atomic(self._unsynced, UNSYNCED_HEADER + "\n")

    def _apply_setting(self) -> None:
        for worker in self.workers.values():
            worker.camera.set_exposure(self.setting.exposure_s, self.setting.gain_db)
        self.trigger.arm(self.setting.exposure_s)

    def _open(self) -> None:
        for worker in self.workers.values():
            worker.camera.open()
        self._apply_setting()

    def _reopen_lost(self) -> None:
        for side, worker in self.workers.items():
            if worker.online or time.time() - worker.lost_at < self.config.reopen_after_s:
                continue
            try:
                worker.camera.open()
                worker.camera.set_exposure(self.setting.exposure_s, self.setting.gain_db)
            except CameraError:
                worker.lost_at = time.time()
                continue
            worker.online = True
            self.stats.reopened[side] += 1
            self.log(f"{side} camera back")

    def _collect(self, trigger: Trigger, sides) -> dict:
        """The frames (or errors) of `trigger` from the cameras in `sides`, waiting at most the grab timeout."""
        got, deadline = {}, time.time() + self.config.grab_timeout_s
        while len(got) < len(sides) and (left := deadline - time.time()) > 0:
            try:
                side, seq, result = self._results.get(timeout=left)
            except queue.Empty:
                break
            if seq == trigger.seq:
                got[side] = result
        return got

    def _mark_lost(self, side: str, why: str) -> None:
        worker = self.workers[side]
        self.stats.lost[side] += 1
        if worker.online:
            worker.online, worker.lost_at = False, time.time()
            self.log(f"{side} camera lost: {why}")

    def _record_unsynced(self, seq: int, left: Frame, right: Frame) -> None:
        self.stats.unsynced += 1
        with open(self._unsynced, "a") as f:
            f.write(f"{seq},{left.t_s:.6f},{right.t_s:.6f},"
                    f"left-right {abs(left.t_s - right.t_s) * 1e3:.3f} ms > {self.config.tolerance_s * 1e3:g} ms\n")

    def _acquire(self) -> tuple[dict, Trigger]:
        """Fire once; the frames that came back, by side, and the trigger."""
        sides = [s for s, w in self.workers.items() if w.online]
        started = time.time()
        trigger = self.trigger.fire()
        prepared = time.time()
        for side in sides:
            self.workers[side].triggers.put(trigger)
        got = self._collect(trigger, sides)
        self._time(prepared - started, got)
        for side in sides:
            result = got.get(side, CameraError("no frame before the timeout"))
            if isinstance(result, Exception):
                self._mark_lost(side, str(result))
        for side in set(self.workers) - set(sides):
            self.stats.lost[side] += 1
        return {s: f for s, f in got.items() if isinstance(f, Frame)}, trigger

    def _time(self, preparation_s: float, got: dict) -> None:
        frames = [f for f in got.values() if isinstance(f, Frame)]
        if not frames:
            return
        n = self.stats.pairs + self.stats.unsynced + 1
        timing = self.stats.timing_s
        for key, value in (("preparation", preparation_s), ("exposure", self.setting.exposure_s),
                           ("transfer", max(f.transfer_s for f in frames))):
            timing[key] += (value - timing[key]) / n
        self.stats.max_frame_rate_hz = max_frame_rate_hz(timing["preparation"], timing["exposure"], timing["transfer"])

    def _store(self, frames: dict, trigger: Trigger) -> None:
        left, right = frames["left"], frames["right"]
        if left.image.shape != right.image.shape:
            self.stats.size_mismatch += 1
            self.log(f"acquisition {trigger.seq}: left image {left.image.shape} and right {right.image.shape} "
                     "differ in size: pair not recorded")
            return
        if abs(left.t_s - right.t_s) > self.config.tolerance_s:
            self._record_unsynced(trigger.seq, left, right)
            return
        self.writer.write(left.image, right.image, left.t_s, right.t_s, left.exposure_s)
        self.stats.pairs += 1
        if self.stats.pairs % self.config.exposure_every == 0:
            self._update_exposure(left, right)

    def _update_exposure(self, left: Frame, right: Frame) -> None:
        c = self.config
        new = auto_exposure([left.image, right.image], self.setting, c.target_brightness, max_exposure_s=c.max_exposure_s)
        if abs(new.exposure_s / self.setting.exposure_s - 1) > 0.02 or abs(new.gain_db - self.setting.gain_db) > 0.1:
            self.setting = new
            self.stats.exposure_changes += 1
            self._apply_setting()

    def run(self, count: int | None = None, duration_s: float | None = None) -> CaptureStats:
        """Capture until `count` acquisitions or `duration_s` have passed (or Ctrl-C); returns the stats."""
        self._open()
        period, start, n = 1.0 / self.config.rate_hz, time.time(), 0
        try:
            while (count is None or n < count) and (duration_s is None or time.time() - start < duration_s):
                frames, trigger = self._acquire()
                if len(frames) == 2:
                    self._store(frames, trigger)
                self._reopen_lost()
                n += 1
                if all(not w.online and getattr(w.camera, "finite", False) for w in self.workers.values()):
                    break  # recorded inputs that ended
                time.sleep(max(0.0, start + n * period - time.time()))
        finally:
            for worker in self.workers.values():
                worker.stop()
                worker.camera.close()
            self.trigger.close()
            self.writer.close()
        return self.stats
