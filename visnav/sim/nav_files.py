"""What the simulated DVL and GPS receiver send, in the formats the real devices produce: Water Linked A50
json_v3 velocity reports plus `host_time_s` (for `nav/dvl.jsonl`) and GGA / RMC sentences stamped on arrival
(`nav/gps.nmea`). Times passed in are Unix seconds; the files are written by stereo_rig.dive's writers.
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from stereo_rig.core.geodesy import ned_to_geodetic
from stereo_rig.dive.dvl import Beam, velocity_message
from stereo_rig.dive.gps import format_angle, gga_sentence, nmea_checksum, write_gps_nmea
from visnav.sim.nav_sensors import DvlReports

KNOTS_PER_M_S = 1.0 / 0.514444
SERIAL_S_PER_CHAR = 10 / 9600  # a GPS receiver's serial line: 9600 baud, 10 bits per character


def dvl_messages(reports: DvlReports, t0_s: float, cfg) -> list[dict]:
    """A50 json_v3 velocity reports (as the device sends them) with the added host receive time."""
    out, cos_b = [], math.cos(math.radians(cfg.beam_angle_deg))
    since = np.diff(reports.t_s, prepend=reports.t_s[:1])
    for k, t in enumerate(reports.t_s):
        beams = tuple(Beam(i, float(reports.beam_velocity_m_s[k, i]), float(reports.beam_range_m[k, i]),
                           _rssi_dbm(reports.beam_range_m[k, i] * cos_b) if reports.beam_valid[k, i] else -95.0,
                           -88.0, bool(reports.beam_valid[k, i])) for i in range(4))
        message = velocity_message(t0_s + t, reports.velocity_m_s[k], bool(reports.valid[k]),
                                   float(reports.altitude_m[k]), float(reports.fom_m_s[k]),
                                   np.eye(3) * reports.fom_m_s[k] ** 2 / 3.0, beams, float(since[k]),
                                   cfg.processing_latency_s)
        message["host_time_s"] = round(t0_s + t + cfg.processing_latency_s + cfg.host_latency_s, 6)
        out.append(message)
    return out


def _rssi_dbm(altitude_m: float) -> float:
    """A plausible echo strength: weaker with distance (spherical spreading)."""
    return -30.0 - 20.0 * math.log10(max(altitude_m, 0.05) + 1.0)


# --------------------------------------------------------------------------------------------------- NMEA

def _sentence(body: str) -> str:
    return f"${body}*{nmea_checksum(body):02X}"


RMC_MODE = {1: "A", 2: "D", 4: "R", 5: "F"}   # RMC mode indicator (NMEA 4.1) of a GGA fix quality


def gps_sentences(t_s: float, lat_deg: float, lon_deg: float, fix: bool, speed_m_s: float, course_deg: float,
                  satellites: int, hdop: float, quality: int = 1, minute_decimals: int = 4) -> tuple[str, str]:
    """A GGA (fix `quality`, positions with `minute_decimals` decimals of minutes) and an RMC sentence (6
    decimals) at Unix time t_s; without a fix, the empty fields a receiver sends."""
    centis = round(t_s * 100)
    g = time.gmtime(centis // 100)
    hms = f"{g.tm_hour:02d}{g.tm_min:02d}{g.tm_sec:02d}.{centis % 100:02d}"
    date = f"{g.tm_mday:02d}{g.tm_mon:02d}{g.tm_year % 100:02d}"
    if not fix:
        return _sentence(f"GPGGA,{hms},,,,,0,00,99.9,,M,,M,,"), _sentence(f"GPRMC,{hms},V,,,,,,,{date},,,N")
    rmc = (f"GPRMC,{hms},A,{format_angle(lat_deg, 2, 'NS', 6)},{format_angle(lon_deg, 3, 'EW', 6)},"
           f"{speed_m_s * KNOTS_PER_M_S:.2f},{course_deg % 360:.1f},{date},,,{RMC_MODE.get(quality, 'A')}")
    return gga_sentence(t_s, lat_deg, lon_deg, 0.0, quality, satellites, hdop, minute_decimals), _sentence(rmc)


def write_nmea(path: Path, t_s: np.ndarray, position_m: np.ndarray, velocity_m_s: np.ndarray, fix: np.ndarray,
               origin_lat_lon: tuple[float, float], satellites: int, hdop: float, quality: int = 1,
               minute_decimals: int = 4) -> None:
    """A GGA then an RMC line per epoch (fix time t_s), each stamped when its last byte arrived at 9600 baud;
    GGA with the receiver's fix `quality` and `minute_decimals` (see `gps_sentences`)."""
    lat, lon = ned_to_geodetic(position_m[:, 0], position_m[:, 1], origin_lat_lon)
    lines = []
    for k, t in enumerate(t_s):
        speed = float(np.hypot(velocity_m_s[k, 0], velocity_m_s[k, 1]))
        course = math.degrees(math.atan2(velocity_m_s[k, 1], velocity_m_s[k, 0]))
        received = t
        for sentence in gps_sentences(t, lat[k], lon[k], bool(fix[k]), speed, course, satellites, hdop, quality,
                                      minute_decimals):
            received += (len(sentence) + 2) * SERIAL_S_PER_CHAR
            lines.append((received, sentence))
    write_gps_nmea(path, lines)
