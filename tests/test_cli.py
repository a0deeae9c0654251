"""Every `visnav` command has --help with an example, and the top-level help lists them all."""
import pytest

from visnav.cli import COMMANDS, main


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_command_has_help_with_an_example(capsys, command):
    with pytest.raises(SystemExit) as exit_:
        main([command, "--help"])
    out = capsys.readouterr().out
    assert exit_.value.code == 0 and "example:" in out and f"visnav {command}" in out


def test_top_level_help_lists_every_command(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["--help"])
    out = capsys.readouterr().out
    assert exit_.value.code == 0 and all(name in out for name in COMMANDS)


def test_unknown_command_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["no-such-command"])
    assert exit_.value.code == 1 and "invalid choice" in capsys.readouterr().err


@pytest.mark.parametrize("argv, flag", [
    (["sonar", "export", "x.bin", "--csv", "o.csv", "--sound-speed", "0"], "--sound-speed"),
    (["sonar", "export", "x.bin", "--csv", "o.csv", "--sound-speed", "nan"], "--sound-speed"),
    (["sonar", "export", "x.bin", "--csv", "o.csv", "--sound-speed", "-1500"], "--sound-speed"),
    (["traj", "a.txt", "b.txt", "--delta", "0"], "--delta"),
    (["rig-design", "--gsd-mm", "1", "--resolution-px", "12.5", "--focal-mm", "3", "--sensor-width-mm", "4",
      "--json", "o.json"], "--resolution-px"),
    (["sync", "video", "l.mp4", "r.mp4", "--json", "o.json", "--max-lag-s", "-1"], "--max-lag-s"),
    (["capture", "--out", "d", "--rate", "0"], "--rate"),
    (["capture", "--out", "d", "--count", "-3"], "--count"),
    (["calibrate", "--left", "l", "--right", "r", "--board", "9x6", "--square", "0", "--out", "c.yaml"], "--square"),
    (["import", "tlog", "x.tlog", "--out", "d", "--water-density", "1.0"], "--water-density"),
])
def test_command_line_values_are_checked_where_they_enter(capsys, argv, flag):
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    err = capsys.readouterr().err
    assert exit_.value.code == 1 and f"argument {flag}" in err and "is not" in err
