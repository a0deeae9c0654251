"""NMEA GPS reader and the shared line splitter."""
import math

import pytest

from stereo_rig.dive.gps import gga_sentence, nmea_checksum, parse_sentence, read_gps_nmea
from stereo_rig.dive.stream_stats import LineBuffer

GGA = "$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47"
RMC = "$GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W*6A"


def test_parse_textbook_sentences():
    gga = parse_sentence(GGA)
    assert gga["lat_deg"] == pytest.approx(48 + 7.038 / 60) and gga["lon_deg"] == pytest.approx(11 + 31 / 60)
    assert gga["alt_m"] == 545.4 and gga["satellites"] == 8 and gga["valid"]
    rmc = parse_sentence(RMC)
    assert rmc["valid"] and rmc["lat_deg"] == pytest.approx(gga["lat_deg"])
    south = gga_sentence(0.0, -33.5, -70.25, 12.0)
    fields = parse_sentence(south)
    assert fields["lat_deg"] == pytest.approx(-33.5) and fields["lon_deg"] == pytest.approx(-70.25)


def test_gps_file_bad_lines_counted(tmp_path):
    no_fix = "GPGGA,123520,,,,,0,00,,,M,,M,,"
    lines = [f"100.0,{GGA}", f"101.0,{GGA[:-2]}00", "102.0,garbage", f"99.0,{GGA}",
             f"103.0,${no_fix}*{nmea_checksum(no_fix):02X}", f"104.0,{RMC}", f"x,{GGA}"]
    path = tmp_path / "gps.nmea"
    path.write_text("\n".join(lines) + "\n")
    log = read_gps_nmea(path)
    assert [f.t_s for f in log.fixes] == [100.0, 103.0, 104.0]
    assert [f.valid for f in log.fixes] == [True, False, True] and math.isnan(log.fixes[1].lat_deg)
    assert log.stats.counts == {"bad_checksum": 1, "garbage": 1, "time_not_increasing": 1, "bad_time_field": 1}
    assert log.stats.first("bad_checksum").line == 2
    assert log.stats.first("bad_checksum").byte_offset == len(lines[0]) + 1


def test_line_buffer_endings_split_anywhere():
    data = b"a1\r\nb22\rc333\n\nd4"
    whole = LineBuffer()
    expected = whole.feed(data) + whole.flush()
    assert [(l, n, o) for l, n, o in expected] == [(b"a1", 1, 0), (b"b22", 2, 4), (b"c333", 3, 8), (b"", 4, 13),
                                                   (b"d4", 5, 14)]
    for cut in range(1, len(data)):
        buf = LineBuffer()
        assert buf.feed(data[:cut]) + buf.feed(data[cut:]) + buf.flush() == expected, cut


def test_device_modules_stay_light():
    import subprocess
    import sys

    code = ("import sys, visnav.devices.dvl_a50, stereo_rig.dive.dvl, stereo_rig.dive.imu, stereo_rig.dive.depth, "
            "stereo_rig.dive.mag, stereo_rig.dive.gps, stereo_rig.dive.velocities, stereo_rig.dive.events, "
            "stereo_rig.dive.info, visnav.devices.pool_run, visnav.devices.transports, visnav.devices.emulators, "
            "visnav.devices.mavlink_out; "
            "heavy = [m for m in ('open3d', 'torch', 'cv2', 'matplotlib') if m in sys.modules]; print(heavy)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_live_nmea_sentences_become_fixes_timed_by_their_receipt():
    from stereo_rig.dive.gps import NmeaStream, gga_sentence
    gga = gga_sentence(0.0, 48.38614, -124.63057, 1.0, 2, 9, 0.8)
    body = "GPRMC,000000.00,A,4823.1684,N,12437.8342,W,0.0,0.0,010126,,"
    rmc = f"${body}*{nmea_checksum(body):02X}"
    stream = NmeaStream("gps-udp")
    fixes = stream.feed((gga + "\r\n" + rmc + "\r\n$GPGGA,bad*00\r\n" + gga[:20]).encode(), 100.0)
    assert [f.kind for f in fixes] == ["GGA"] and fixes[0].t_s == 100.0 and fixes[0].quality == 2
    assert fixes[0].lat_deg == pytest.approx(48.38614, abs=1e-6) and fixes[0].hdop == pytest.approx(0.8)
    assert stream.stats.counts["ignored_sentence"] == 1 and stream.stats.skipped == 2   # RMC beside GGA, bad one
    assert [f.kind for f in stream.feed((gga[20:] + "\n").encode(), 101.0)] == ["GGA"]     # the split line, whole


def test_one_fix_with_a_wrong_time_costs_only_itself(tmp_path):
    """Found by fuzzing: a t_s years ahead made every later fix "time_not_increasing"."""
    t = [1.7e9, 1.7e9 + 1, 3.7e9 + 2, 1.7e9 + 3, 1.7e9 + 4]
    path = tmp_path / "gps.nmea"
    path.write_text("".join(f"{x:.3f},{gga_sentence(x, 43.7, 7.3)}\n" for x in t))
    log = read_gps_nmea(path)
    assert [f.t_s for f in log.fixes] == [t[0], t[1], t[3], t[4]]
    assert log.stats.counts == {"time_not_increasing": 1} and log.stats.skips[0].line == 3
