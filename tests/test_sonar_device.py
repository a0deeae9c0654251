"""The Ping360's rules (visnav.sonar.device) against the vendor's rule worked by hand, and the simulator and the
driver agreeing on them."""
import math

import numpy as np
import pytest

from visnav.sim import sonar_scan
from visnav.sim.sonar_scan import SonarConfig, simulate_sonar
from visnav.sim.vehicle import VehiclePath
from visnav.sonar import device as D
from visnav.sonar import protocol as P
from visnav.sonar.emulator import Ping360Emulator
from visnav.sonar.live import Ping360, ScanSettings
from visnav.sonar.viewer_log import ScanLineReader


@pytest.mark.parametrize("range_m, samples, ticks, duration_us", [
    # 2 x 20 / (1200 x 1500 x 25 ns) = 888.9 -> 888 (22.2 us); 888 ticks reach 19.98 m;
    # 8000 x 19.98 / 1500 = 106.56 -> 107 us, above 2.5 x 22.2 = 55.5 us, below min(500, 64 x 22.2)
    (20.0, 1200, 888, 107),
    # 2 x 1 / (200 x 1500 x 25 ns) = 266.7 -> 266 (6.65 us); 266 ticks reach 0.9975 m;
    # 8000 x 0.9975 / 1500 = 5.32 -> 5 us, raised to 2.5 x 6.65 = 16.6 -> 16 us, below min(500, 425.6)
    (1.0, 200, 266, 16),
    # the real log: 1.98 m with 1200 samples is 88 ticks exactly, 8000 x 1.98 / 1500 = 10.56 -> 11 us
    (1.98, 1200, 88, 11),
])
def test_the_vendor_rule_worked_by_hand(range_m, samples, ticks, duration_us):
    assert D.sample_period_ticks(range_m, samples, 1500.0) == ticks
    assert D.transmit_duration_us(ticks, samples, 1500.0) == duration_us
    settings = ScanSettings(range_m=range_m, number_of_samples=samples)
    assert (settings.sample_period_ticks, settings.transmit_duration_us) == (ticks, duration_us)


def test_the_transmit_duration_is_held_to_the_firmware_limits():
    assert D.transmit_duration_us(40000, 1200, 1500.0) == 500            # 8000 x 900 m / 1500 us: the 500 us cap
    assert D.transmit_duration_us(80, 1, 1500.0) == 5                   # 0 us from the range, 5 from 2.5 periods
    for ticks in (80, 200, 2000):
        for samples in (1, 200, 1200):
            d = D.transmit_duration_us(ticks, samples)
            period_us = ticks * 0.025
            assert D.MIN_TRANSMIT_US <= d <= min(D.MAX_TRANSMIT_US, 64 * period_us)
            assert d >= min(2.5 * period_us, D.MAX_TRANSMIT_US, 64 * period_us) - 1


def test_range_from_ticks_and_back():
    ticks = D.sample_period_ticks(20.0, 1200, 1480.0)
    assert 0 <= 20.0 - D.range_m(ticks, 1200, 1480.0) < D.range_m(1, 1200, 1480.0)   # truncated: never beyond
    assert D.sample_period_ticks(50.0, 1200, 1500.0) == int(2 * 50.0 / (1200 * 1500.0 * 25e-9))
    # two-way travel: the echo of a sample at r returns after 2 r / c
    line = P.decode_device_data(P.decode_frame(P.encode_device_data(0, np.zeros(100), sample_period_ticks=ticks)))
    r = line.sample_ranges_m(1480.0)
    assert np.allclose(np.diff(r), ticks * 25e-9 * 1480.0 / 2)
    assert r[0] == pytest.approx(0.5 * ticks * 25e-9 * 1480.0 / 2)
    assert r[-1] < line.range_m(1480.0) < r[-1] + (r[1] - r[0])


def test_settings_the_device_cannot_run_are_refused():
    with pytest.raises(D.SonarSettingsError, match="sample period of 44 ticks, outside 80..40000"):
        D.sample_period_ticks(1.0, 1200, 1500.0)
    with pytest.raises(D.SonarSettingsError, match="number_of_samples 2000"):
        D.sample_period_ticks(10.0, 2000, 1500.0)
    with pytest.raises(D.SonarSettingsError, match="must be positive"):
        D.sample_period_ticks(0.0, 100, 1500.0)
    with pytest.raises(D.SonarSettingsError, match="gain_setting 3"):
        D.check_gain(3)


def test_angles_in_gradians():
    assert D.grad_to_rad(100) == pytest.approx(math.pi / 2)
    np.testing.assert_allclose(D.grad_to_rad(np.array([0, 200, 300])), [0, math.pi, 1.5 * math.pi])
    assert D.rad_to_grad(-math.pi / 2) == 300 and D.rad_to_grad(2 * math.pi) == 0
    np.testing.assert_array_equal(D.rad_to_grad(np.array([0.0, 0.0157, math.pi])), [0, 1, 200])


class _EmulatorLink:
    """A transport straight into an emulator: what the driver writes is answered at once."""

    def __init__(self):
        self.emulator, self._pending = Ping360Emulator(), b""

    def write(self, data: bytes) -> None:
        self._pending += self.emulator.respond(data)

    def read(self, timeout_s: float) -> bytes:
        data, self._pending = self._pending, b""
        return data

    def close(self) -> None:
        pass


def test_simulator_and_driver_agree(tmp_path, monkeypatch):
    """For a grid of ranges and sample counts, the simulator's logged scan lines carry the sample period and
    transmit duration that the driver commands."""
    monkeypatch.setattr(sonar_scan, "ping360_samples", lambda world, T, angle, n, *a, **k: np.zeros(n, np.uint8))
    t = np.linspace(0.0, 0.5, 6)
    path = VehiclePath(t, np.zeros((6, 3)), np.zeros((6, 3)))
    checked = 0
    for sound_speed in (1480.0, 1500.0):
        for range_m in (1.0, 2.0, 7.5, 20.0, 50.0):
            for samples in (200, 600, 1200):
                try:
                    D.sample_period_ticks(range_m, samples, sound_speed)
                except D.SonarSettingsError:
                    continue
                log = tmp_path / f"{sound_speed}_{range_m}_{samples}.bin"
                cfg = SonarConfig(range_m=range_m, number_of_samples=samples)
                simulate_sonar(None, path, cfg, sound_speed, np.random.default_rng(0), log, "2026-01-01T00:00:00")
                simulated = next(iter(ScanLineReader(log))).data
                link = _EmulatorLink()
                settings = ScanSettings(range_m=range_m, number_of_samples=samples, sound_speed_m_s=sound_speed)
                Ping360(link).ping(0, settings)
                command = P.decode_transducer(link.emulator.commands[0])
                assert (command.sample_period_ticks, command.transmit_duration_us, command.number_of_samples) == \
                    (simulated.sample_period_ticks, simulated.transmit_duration_us, simulated.number_of_samples)
                checked += 1
    assert checked == 28                      # 1 m with 1200 samples is below the 80-tick period: skipped
