"""Checks an installed vehicle build (run by blueos/install.sh): `visnav nav --live --help` runs, the live
navigation's modules import none of the heavy libraries, and the installed metadata's `vehicle` extra asks for
none of them. Exit status 1 with one line naming what is wrong."""
import contextlib
import io
import sys
from importlib.metadata import requires

HEAVY = ("open3d", "gtsam", "pycolmap", "torch", "laspy", "rasterio", "plotly", "distributed", "matplotlib")
LIVE_MODULES = ("visnav.nav.live", "visnav.devices.mavlink_in", "visnav.devices.mavlink_out",
                "visnav.devices.transports", "visnav.devices.dvl_a50", "visnav.odometry.live", "stereo_rig.capture")


def main() -> int:
    import importlib

    from visnav.cli import main as cli

    with contextlib.redirect_stdout(io.StringIO()) as help_text:
        try:
            cli(["nav", "--live", "--help"])
        except SystemExit as exit_:
            if exit_.code:
                print(f"visnav nav --live --help exited with {exit_.code}")
                return 1
    if "--mavlink" not in help_text.getvalue():
        print("visnav nav --live --help does not show --mavlink")
        return 1
    for name in LIVE_MODULES:
        importlib.import_module(name)
    loaded = sorted(m for m in HEAVY if m in sys.modules)
    if loaded:
        print(f"the live navigation imported {', '.join(loaded)}")
        return 1
    vehicle = [r for r in requires("underwater-visnav") or [] if "extra" not in r or '"vehicle"' in r]
    heavy = sorted(h for h in HEAVY for r in vehicle if r.split(";")[0].strip().lower().startswith(h))
    if heavy:
        print(f"the vehicle install asks for {', '.join(heavy)}")
        return 1
    print(f"vehicle install ok: {len(vehicle)} requirements, live navigation imports none of {', '.join(HEAVY)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
