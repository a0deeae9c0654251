"""The geodetic origin of a dive's local NED: dive.toml's [origin], else the first GPS position fix."""
from stereo_rig.dive.gps import gga_sentence, write_gps_nmea
from stereo_rig.dive.info import GPS, Dive, DiveInfo, Mount, write_dive_info
from stereo_rig.dive.origin import local_origin

T0 = 1767225600.0


def dive(folder, origin=None, fixes=None):
    sensors = {"gps": Mount()} if fixes is not None else {}
    write_dive_info(folder, DiveInfo("d", T0, origin_lat_lon=origin, sensors=sensors))
    if fixes is not None:
        write_gps_nmea(folder / GPS, [(T0 + k, gga_sentence(T0 + k, lat, lon, quality=q))
                                      for k, (lat, lon, q) in enumerate(fixes)])
    return Dive(folder)


def test_the_first_measured_fix_is_the_origin_without_one_in_dive_toml(tmp_path):
    fixes = [(10.0, 20.0, 0), (10.5, 20.5, 6), (11.0, 21.0, 4), (12.0, 22.0, 1)]   # no fix, dead reckoned, RTK
    origin = local_origin(dive(tmp_path, fixes=fixes))
    assert abs(origin.lat_deg - 11.0) < 1e-7 and abs(origin.lon_deg - 21.0) < 1e-7
    assert origin.source.startswith("first GPS fix (nav/gps.nmea line 3")


def test_dive_toml_wins_and_no_origin_is_none(tmp_path):
    (tmp_path / "a").mkdir(), (tmp_path / "b").mkdir()
    given = local_origin(dive(tmp_path / "a", (43.69, 7.29), [(11.0, 21.0, 1)]))
    assert given.lat_lon == (43.69, 7.29) and given.source == "dive.toml [origin]"
    assert local_origin(dive(tmp_path / "b", fixes=[(0.0, 0.0, 0), (1.0, 1.0, 6)])) is None
