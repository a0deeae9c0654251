"""`visnav import nmea`: a receiver's plain NMEA log, timed by its own sentences, across midnight."""
import calendar
import json

import pytest

from stereo_rig.dive.gps import nmea_checksum, read_gps_nmea
from stereo_rig.dive.info import Dive
from visnav.cli import main
from visnav.importers.dive_writer import LogImportError
from visnav.importers.nmea import read_nmea

NEW_YEAR_S = calendar.timegm((2025, 1, 1, 0, 0, 0))


def _s(body):
    return f"${body}*{nmea_checksum(body):02X}"


def _gga(hhmmss, lat_min=41.4, quality=1):
    return _s(f"GPGGA,{hhmmss},43{lat_min:08.5f},N,00717.40000,E,{quality},09,0.9,3.5,M,47.0,M,,")


def _rmc(hhmmss, ddmmyy, lat_min=41.4):
    return _s(f"GPRMC,{hhmmss},A,43{lat_min:08.5f},N,00717.40000,E,0.5,90.0,{ddmmyy},,,A")


def _write(path, lines):
    path.write_text("\r\n".join(lines) + "\r\n")
    return path


def test_times_come_from_the_sentences_across_midnight(tmp_path):
    lines = [_gga("235958.00", quality=0),                       # 1: before any date, no fix yet
             _rmc("235959.00", "311224"), _gga("235959.00"),      # 2-3: one epoch: the GGA kept
             _s("GPGSV,3,1,09,01,40,083,46"),                     # 4: ignored type
             _gga("000000.00", lat_min=41.5),                     # 5: after midnight, no date yet: next day
             _gga("000001.00")[:-2] + "00",                       # 6: corrupt checksum
             "\x00\x17garbage",                                   # 7
             _rmc("000002.00", "010125"), _gga("000002.50")]      # 8-9
    log = _write(tmp_path / "receiver.nmea", lines)
    out = tmp_path / "dive"
    assert main(["import", "nmea", str(log), "--out", str(out)]) == 0
    gps = read_gps_nmea(out / "nav/gps.nmea")
    t = [f.t_s - NEW_YEAR_S for f in gps.fixes]
    assert t == pytest.approx([-2.0, -1.0, 0.0, 2.0, 2.5])
    assert [f.kind for f in gps.fixes] == ["GGA", "GGA", "GGA", "RMC", "GGA"] and gps.stats.skipped == 0
    assert not gps.fixes[0].valid and gps.fixes[2].lat_deg == pytest.approx(43 + 41.5 / 60)
    text = (out / "nav/gps.nmea").read_text().splitlines()
    assert text[1].split(",", 1)[1] == lines[2]                     # sentences as received
    info = Dive(out).info
    assert info.start_time_s == pytest.approx(NEW_YEAR_S - 2.0)
    assert info.origin_lat_lon == pytest.approx((43 + 41.4 / 60, 7 + 17.4 / 60))   # the first valid fix
    assert "UTC of the NMEA sentences" in info.start_time_source
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["skipped"] == {"bad_checksum": 1, "garbage": 1}
    assert any(n.startswith(f"{log}:6: skipped: bad_checksum") for n in manifest["notes"])
    assert any(n.startswith(f"{log}:7: skipped: garbage") for n in manifest["notes"])
    assert "ignored sentence types: GSV 1" in manifest["notes"]


def test_zda_dates_gga_and_time_going_back_is_skipped(tmp_path):
    log = _write(tmp_path / "zda.nmea", [_s("GPZDA,120000.00,15,06,2024,00,00"), _gga("120000.00"),
                                         _gga("120001.00"), _gga("115000.00"), _gga("120002.00")])
    s = read_nmea(log, 1025.0)
    noon = calendar.timegm((2024, 6, 15, 12, 0, 0))
    assert [t - noon for t, _ in s.gps] == pytest.approx([0.0, 1.0, 2.0])
    assert s.skipped == {"time_not_increasing": 1}
    assert any(":4: skipped: time_not_increasing" in n for n in s.notes)


def test_a_log_without_a_date_needs_one(tmp_path, capsys):
    log = _write(tmp_path / "gga.nmea", [_gga("083000.00"), _gga("083001.00")])
    with pytest.raises(LogImportError, match="no RMC or ZDA sentence gives the date: pass --date"):
        read_nmea(log, 1025.0)
    out = tmp_path / "dive"
    assert main(["import", "nmea", str(log), "--out", str(out), "--date", "2024-03-05"]) == 0
    assert read_gps_nmea(out / "nav/gps.nmea").fixes[0].t_s == calendar.timegm((2024, 3, 5, 8, 30, 0))


def test_a_file_without_sentences_is_refused(tmp_path):
    log = _write(tmp_path / "x.nmea", ["hello", _gga("083000.00")[:-1] + "Z"])
    with pytest.raises(LogImportError, match=r"x.nmea: no GGA, RMC or ZDA sentence .* \(2 bad lines\)"):
        read_nmea(log, 1025.0)


def test_one_sentence_with_a_wrong_time_costs_only_itself(tmp_path):
    """Found by fuzzing: a GGA whose time jumped 7 h ahead made every later sentence "time_not_increasing"."""
    log = _write(tmp_path / "jump.nmea", [_s("GPZDA,120000.00,15,06,2024,00,00"), _gga("120000.00"),
                                          _gga("190001.00"), _gga("120002.00"), _gga("120003.00")])
    s = read_nmea(log, 1025.0)
    noon = calendar.timegm((2024, 6, 15, 12, 0, 0))
    assert [t - noon for t, _ in s.gps] == pytest.approx([0.0, 2.0, 3.0])
    assert s.skipped == {"time_not_increasing": 1}
    assert any(":3: skipped: time_not_increasing" in n for n in s.notes)
