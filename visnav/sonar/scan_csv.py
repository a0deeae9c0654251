"""CSV rows of Ping360 scan lines: the line's settings and range, then its samples (what `visnav sonar export`
and `visnav sonar live --csv` write)."""
from __future__ import annotations

from visnav.sonar.protocol import DeviceData

CSV_COLUMNS = ("time", "angle_grad", "gain", "transmit_duration_us", "sample_period_ticks",
               "transmit_frequency_khz", "number_of_samples", "range_m")
_SAMPLE_TEXT = tuple(str(v) for v in range(256))     # a table lookup formats samples twice as fast as str()


def csv_header(number_of_samples: int) -> str:
    """The header line: the scan line's fields, then one column per sample (sample_0 nearest the head)."""
    return ",".join(CSV_COLUMNS + tuple(f"sample_{i}" for i in range(number_of_samples)))


def csv_row(time_s: float, line: DeviceData, sound_speed_m_s: float) -> str:
    """One row: `time_s` (3 decimals), the line's settings, its range (m) at `sound_speed_m_s`, its samples."""
    head = (f"{time_s:.3f},{line.angle_grad},{line.gain_setting},{line.transmit_duration_us},"
            f"{line.sample_period_ticks},{line.transmit_frequency_khz},{line.number_of_samples},"
            f"{line.range_m(sound_speed_m_s):.4f}")
    return head + "," + ",".join(map(_SAMPLE_TEXT.__getitem__, line.data.tolist()))
