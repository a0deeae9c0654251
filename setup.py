"""The build step that ships configs/ in the wheel; everything else about the package is in pyproject.toml.

configs/*.toml and configs/scenarios/*.toml stay at the repository root, where commands and checks read them,
and are copied into the built package as stereo_rig/core/configs/, where stereo_rig.core.config_files finds
them (importlib.resources) when the package is installed rather than run from a checkout.
"""
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

CONFIGS = Path(__file__).resolve().parent / "configs"
PACKAGED = Path("stereo_rig", "core", "configs")


class BuildPyWithConfigs(build_py):
    """build_py, then the configuration files copied into the build."""

    def run(self):
        super().run()
        for source in sorted(CONFIGS.rglob("*.toml")):
            target = Path(self.build_lib, PACKAGED, source.relative_to(CONFIGS))
            self.mkpath(str(target.parent))
            self.copy_file(str(source), str(target))


setup(cmdclass={"build_py": BuildPyWithConfigs})
