"""The Earth's magnetic field at the dive site from the World Magnetic Model, and what the filter does with it.

`model_field` evaluates WMM (through pygeomag: WMM2025 for 2025-2030, the older models before, WMM2025
extrapolated after 2030) at a latitude, longitude and Unix time. `resolve_field` turns the filter's
`mag_declination_deg` / `mag_inclination_deg` settings into numbers: "auto" takes the model's value at the
dive's origin (dive.toml [origin], else its first GPS fix) on the dive's date; a configured number overrides
it; without an origin "auto" stays unresolved and the heading stays magnetometer-relative (declination 0,
tilt-compensated heading only). `field_agreement` compares the field the magnetometer measured (levelled
with the filter's attitude) with the model: a different inclination, or a magnitude that differs or varies
along the dive, points at iron nearby (steel structures, a pool's rebar) and is reported as a warning.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from datetime import datetime, timezone

import numpy as np

INCLINATION_TOLERANCE_DEG = 5.0       # measured against model before warning
MAGNITUDE_TOLERANCE = 0.15            # relative, against the model (when the file is in uT)
SPREAD_TOLERANCE = 0.05               # relative standard deviation of the magnitude along the dive


@dataclass(frozen=True)
class SiteField:
    """The model's field at one place and time: declination (deg, east of true north positive), inclination
    (deg, down positive), total intensity and its north, east, down components (nT), the model's name."""
    declination_deg: float
    inclination_deg: float
    intensity_nT: float
    ned_nT: tuple[float, float, float]
    model: str
    lat_deg: float
    lon_deg: float
    decimal_year: float

    def as_dict(self) -> dict:
        return {"model": self.model, "lat_deg": self.lat_deg, "lon_deg": self.lon_deg,
                "decimal_year": round(self.decimal_year, 4), "declination_deg": round(self.declination_deg, 3),
                "inclination_deg": round(self.inclination_deg, 3), "intensity_nT": round(self.intensity_nT, 1),
                "ned_nT": [round(x, 1) for x in self.ned_nT]}


def decimal_year(t_s: float) -> float:
    """The decimal year of Unix time t_s (UTC)."""
    d = datetime.fromtimestamp(t_s, tz=timezone.utc)
    start = datetime(d.year, 1, 1, tzinfo=timezone.utc).timestamp()
    end = datetime(d.year + 1, 1, 1, tzinfo=timezone.utc).timestamp()
    return d.year + (t_s - start) / (end - start)


def model_field(lat_deg: float, lon_deg: float, t_s: float, altitude_m: float = 0.0) -> SiteField | None:
    """WMM's field at (lat, lon, altitude above the ellipsoid) at Unix time t_s; None before 2010 (no model)."""
    from pygeomag import GeoMag

    year = decimal_year(t_s)
    if year < 2010.0:
        return None
    gm = GeoMag(base_year=min(year, 2029.99))
    r = gm.calculate(glat=lat_deg, glon=lon_deg, alt=altitude_m / 1000.0, time=year, allow_date_outside_lifespan=True)
    return SiteField(float(r.d), float(r.i), float(r.f), (float(r.x), float(r.y), float(r.z)), str(gm.model),
                     float(lat_deg), float(lon_deg), year)


def resolve_field(config, origin_lat_lon: tuple[float, float] | None, t_s: float, origin_from: str = "origin"):
    """(config with numeric declination and inclination where "auto" could be resolved, the JSON record of
    what was used). `origin_from` says where the origin came from (dive.toml [origin], first GPS fix)."""
    site = None if origin_lat_lon is None else model_field(origin_lat_lon[0], origin_lat_lon[1], t_s)
    record: dict = {"model": None if site is None else site.as_dict()}
    values = {}
    for key in ("mag_declination_deg", "mag_inclination_deg"):
        value = getattr(config, key)
        if value != "auto":
            record[key] = {"value": float(value), "source": "configured"}
        elif site is not None:
            values[key] = site.declination_deg if key == "mag_declination_deg" else site.inclination_deg
            record[key] = {"value": round(values[key], 3), "source": f"{site.model} at the {origin_from}"}
        else:
            record[key] = {"value": None, "source": "unknown"}
    if origin_lat_lon is None:
        record["note"] = ("no geographic origin (dive.toml [origin]) and no GPS fix: the site's field is unknown; "
                          "the heading stays magnetometer-relative (declination 0, tilt-compensated heading)")
    elif site is None:
        record["note"] = f"no world magnetic model for {decimal_year(t_s):.1f}: the site's field is unknown"
    return replace(config, **values), record


def declination_rad(config) -> float:
    """The declination the filter adds to magnetic headings: 0 while "auto" is unresolved."""
    v = config.mag_declination_deg
    return 0.0 if v == "auto" else math.radians(float(v))


def inclination_deg(config) -> float:
    """The inclination whose field direction the filter fuses; NaN (tilt-compensated heading only) while
    "auto" is unresolved or when configured NaN."""
    v = config.mag_inclination_deg
    return math.nan if v == "auto" else float(v)


def field_agreement(m_b: np.ndarray, R_nb: np.ndarray, site: dict | None) -> dict:
    """The measured field against the model's: `m_b` (N,3) calibrated samples in the body frame (any unit),
    `R_nb` (N,3,3) the filter's attitude at their times, `site` a SiteField.as_dict() (or None). Returns the
    measured inclination (median, deg), magnitude (median and relative standard deviation), the
    horizontal component's relative standard deviation (what the heading sees) and the warnings."""
    m_n = np.einsum("nij,nj->ni", R_nb, m_b)
    incl = np.degrees(np.arctan2(m_n[:, 2], np.hypot(m_n[:, 0], m_n[:, 1])))
    norm = np.linalg.norm(m_b, axis=1)
    med = float(np.median(norm))
    spread = float(norm.std() / norm.mean()) if med > 0 else math.inf
    horiz = np.hypot(m_n[:, 0], m_n[:, 1])
    h_spread = float(horiz.std() / horiz.mean()) if horiz.mean() > 0 else math.inf
    out = {"inclination_deg": round(float(np.median(incl)), 2), "magnitude_median": round(med, 4),
           "magnitude_spread": round(spread, 4), "horizontal_spread": round(h_spread, 4), "warnings": []}
    if h_spread > 2 * SPREAD_TOLERANCE:
        out["warnings"].append(f"the horizontal field varies by {100 * h_spread:.0f} % (1 sigma) along the dive: "
                               "the magnetic heading is disturbed (iron nearby, or an uncalibrated magnetometer)")
    if spread > SPREAD_TOLERANCE:
        out["warnings"].append(f"the measured field's magnitude varies by {100 * spread:.0f} % (1 sigma) along the dive: "
                               "iron nearby (steel structures) or an uncalibrated magnetometer")
    if site is not None:
        d_incl = out["inclination_deg"] - site["inclination_deg"]
        out["inclination_minus_model_deg"] = round(d_incl, 2)
        if abs(d_incl) > INCLINATION_TOLERANCE_DEG:
            out["warnings"].append(f"the measured inclination {out['inclination_deg']:.1f} deg differs from the "
                                   f"model's {site['inclination_deg']:.1f} deg: iron nearby or a bad calibration")
        model_uT = site["intensity_nT"] / 1000.0
        if 0.5 < med / model_uT < 2.0:        # the file is in uT: its magnitude can be compared with the model
            out["magnitude_over_model"] = round(med / model_uT, 3)
            if abs(med / model_uT - 1.0) > MAGNITUDE_TOLERANCE:
                out["warnings"].append(f"the measured field {med:.1f} uT differs from the model's {model_uT:.1f} uT "
                                       "by more than 15 %: iron nearby or a bad calibration")
    return out
