"""The vehicle install: pyproject's light core plus `vehicle` extra asks for no heavy library and `all` for
everything; the live navigation imports none of them; the BlueOS extension's install script installs the
project and its check passes (in a throw-away environment, without the network)."""
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HEAVY = {"open3d", "gtsam", "pycolmap", "torch", "laspy", "rasterio", "plotly", "distributed", "matplotlib"}


def _name(requirement: str) -> str:
    return re.split(r"[\[<>=!~; ]", requirement, maxsplit=1)[0].lower()


def _resolve(project: dict, extras: list[str]) -> set[str]:
    """Distribution names of the core plus `extras`, self-references (underwater-visnav[...]) expanded."""
    optional = project["optional-dependencies"]
    names, todo = {_name(r) for r in project["dependencies"]}, list(extras)
    while todo:
        for req in optional[todo.pop()]:
            if _name(req) == project["name"]:
                todo += re.search(r"\[(.*)\]", req).group(1).split(",")
            else:
                names.add(_name(req))
    return names


def test_vehicle_extra_excludes_the_heavy_libraries_and_all_has_everything():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    vehicle = _resolve(project, ["vehicle"])
    assert {"numpy", "scipy", "opencv-contrib-python-headless", "filterpy", "pyserial", "pymavlink"} <= vehicle
    assert not vehicle & HEAVY
    everything = {_name(r) for extra, reqs in project["optional-dependencies"].items() if extra not in ("test", "gpu")
                  for r in reqs} - {project["name"]}
    assert everything | {_name(r) for r in project["dependencies"]} == _resolve(project, ["all"])
    assert HEAVY - {"torch"} <= _resolve(project, ["all"])
    assert "'.[all,test]'" in (ROOT / "Makefile").read_text()                # make install: everything


def test_live_navigation_imports_no_heavy_library():
    code = ("import sys, contextlib, io\n"
            "from visnav.cli import main\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    try: main(['nav', '--live', '--help'])\n"
            "    except SystemExit: pass\n"
            "import visnav.nav.live, visnav.devices.mavlink_in, visnav.devices.mavlink_out, visnav.odometry.live\n"
            "import visnav.devices.emulators, stereo_rig.capture\n"
            f"print(sorted({{m.split('.')[0] for m in sys.modules}} & set({sorted(HEAVY)!r})))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_blueos_install_script_installs_and_checks_the_vehicle_build(tmp_path):
    """blueos/install.sh, as the Dockerfile runs it, into a fresh environment that sees this one's packages
    (no network: --no-deps --no-build-isolation --no-index); the installed package, not the checkout, is checked."""
    source = tmp_path / "source"
    skip = shutil.ignore_patterns("__pycache__", "*.egg-info", "build")
    for name in ("stereo_rig", "recon", "visnav", "configs", "blueos"):
        shutil.copytree(ROOT / name, source / name, ignore=skip)
    for name in ("pyproject.toml", "setup.py", "README.md", "MANIFEST.in"):
        shutil.copy(ROOT / name, source / name)
    docker = (ROOT / "blueos" / "Dockerfile").read_text()
    assert "/app/blueos/install.sh /app" in docker and 'LABEL permissions=' in docker and '"NetworkMode": "host"' in docker
    env_dir = tmp_path / "env"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(env_dir)], check=True)
    python = env_dir / "bin" / "python"
    site = subprocess.run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          capture_output=True, text=True, check=True).stdout.strip()
    Path(site, "outer.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")   # pip, setuptools, numpy...
    env = {**os.environ, "PYTHON": str(python), "VISNAV_PIP_ARGS": "--no-deps --no-build-isolation --no-index -q"}
    env.pop("PYTHONPATH", None)
    run = subprocess.run(["sh", str(source / "blueos" / "install.sh"), str(source)], env=env, capture_output=True,
                         text=True, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "vehicle install ok" in run.stdout
    where = subprocess.run([python, "-c", "import visnav; print(visnav.__file__)"], cwd=tmp_path, capture_output=True,
                           text=True, check=True).stdout
    assert where.startswith(site)                                          # the installed copy
