"""Logging: -q silences the summaries, -v shows debug records, before or after the command; --version."""
import importlib.metadata
import logging

import numpy as np
import pytest

from stereo_rig.core.log import configure_logging
from stereo_rig.core.trajectory import write_kitti_poses
from visnav.cli import main


@pytest.fixture
def pair(tmp_path):
    poses = np.tile(np.eye(4), (5, 1, 1))
    poses[:, 0, 3] = np.arange(5)
    write_kitti_poses(tmp_path / "p.txt", poses)
    return [str(tmp_path / "p.txt"), str(tmp_path / "p.txt"), "--json", str(tmp_path / "e.json")]


def test_summary_on_stderr_by_default_and_silenced_by_quiet(pair, capsys):
    assert main(["traj", *pair]) == 0
    out, err = capsys.readouterr()
    assert out == "" and err.startswith("visnav: 5 poses over 4.00 m") and "arguments" not in err
    assert main(["traj", *pair, "-q"]) == 0
    assert capsys.readouterr() == ("", "")
    assert main(["--quiet", "traj", *pair]) == 0
    assert capsys.readouterr() == ("", "")


def test_verbose_shows_debug_records_before_or_after_the_command(pair, capsys):
    for argv in (["-v", "traj", *pair], ["traj", *pair, "--verbose"]):
        assert main(argv) == 0
        err = capsys.readouterr().err
        assert "visnav: arguments: {" in err and "'command': 'traj'" in err and "visnav: 5 poses" in err


def test_version_names_the_distribution_and_the_libraries(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    out = capsys.readouterr().out
    assert exit_.value.code == 0
    assert f"underwater-visnav) {importlib.metadata.version('underwater-visnav')}" in out
    assert f"numpy {np.__version__}" in out and "opencv " in out and "python 3." in out


def test_log_file_has_timestamps_and_warnings_are_marked(tmp_path, capsys):
    configure_logging(-1, tmp_path / "logs" / "run.log")
    logger = logging.getLogger("visnav.test_core_log")
    logger.info("an info record")
    logger.warning("a warning record")
    configure_logging(0)                              # closes the file
    assert capsys.readouterr().err == "visnav: warning: a warning record\n"
    lines = (tmp_path / "logs" / "run.log").read_text().splitlines()
    assert len(lines) == 2 and lines[0][:2] == "20" and lines[0].endswith("INFO visnav.test_core_log: an info record")
