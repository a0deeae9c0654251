"""Every known error of the three packages derives from VisnavError, which the command line reports."""
import importlib
import inspect
from pathlib import Path

from stereo_rig.core.errors import VisnavError
from visnav.cli import main

ROOT = Path(__file__).resolve().parents[1]
# Exception classes that are not errors a user sees, with the reason
NOT_KNOWN_ERRORS = {
    "stereo_rig.dive.dvl.BadLine": "control flow inside the A50 parser: an item to skip, counted, never raised out",
}


def _modules():
    for package in ("stereo_rig", "recon", "visnav"):
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            yield ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def test_every_exception_class_derives_from_visnav_error():
    found, stray = [], []
    for name in _modules():
        module = importlib.import_module(name)
        for cls_name, cls in inspect.getmembers(module, inspect.isclass):
            if cls.__module__ != name or not issubclass(cls, BaseException):
                continue
            found.append(cls)
            if not issubclass(cls, VisnavError) and f"{name}.{cls_name}" not in NOT_KNOWN_ERRORS:
                stray.append(f"{name}.{cls_name}")
    assert not stray, f"exceptions not deriving from VisnavError: {stray}"
    assert len(found) > 30        # the walk saw the project's errors (ConfigError, PairsError, ...)


def test_cli_reports_a_known_error_in_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.txt"
    bad.write_text("0 1 2\n")
    assert main(["traj", str(bad), str(bad)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("visnav traj: error:") and "bad.txt" in err and err.count("\n") == 1
