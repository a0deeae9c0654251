"""The shared bounds of config fields, command-line values and function arguments."""
import argparse
from dataclasses import dataclass

import pytest

from stereo_rig.core.config import ConfigError, Range, field, fraction, load_section, non_negative, positive
from stereo_rig.rig_design import RigDesignError, max_baseline_mm


def test_range_bounds_and_wording():
    assert positive(1e-9) and not positive(0) and not positive(float("nan"))
    assert non_negative(0) and not non_negative(-1e-9)
    assert fraction(0) and not fraction(1)
    assert str(positive) == "positive" and str(non_negative) == "non-negative"
    assert str(Range(1)) == ">= 1" and str(Range(0, 1, lo_open=True)) == "in (0, 1]"


@dataclass(frozen=True)
class _Section:
    speed_m_s: float = field(1.0, positive)
    share: float = field(0.5, Range(0, 1), "a share")


def test_field_check_names_the_key_and_the_bounds():
    assert load_section(_Section, {"speed_m_s": 2}).speed_m_s == 2.0
    with pytest.raises(ConfigError, match=r"f.toml.speed_m_s: 0 is out of range \(positive\)"):
        load_section(_Section, {"speed_m_s": 0}, "f.toml")
    with pytest.raises(ConfigError, match=r"share: 2 is out of range \(a share\)"):
        load_section(_Section, {"share": 2})


def test_check_raises_the_callers_error():
    with pytest.raises(RigDesignError, match="gsd_mm must be positive, got 0"):
        max_baseline_mm(0.0, 1000)
    with pytest.raises(RigDesignError, match=r"overlap must be in \[0, 1\), got 1"):
        max_baseline_mm(1.0, 1000, overlap=1.0)
    assert Range(0, 10).check(3, "x") == 3
    with pytest.raises(ConfigError, match=r"x must be in \[0, 10\], got 11"):
        Range(0, 10).check(11, "x")


def test_arg_type_parses_and_bounds():
    parse = Range(1).arg_type(int)
    assert parse("3") == 3
    with pytest.raises(argparse.ArgumentTypeError, match="not an integer"):
        parse("x")
    with pytest.raises(argparse.ArgumentTypeError, match="not >= 1"):
        parse("0")


def test_a_fixed_length_list_of_the_wrong_length_is_named():
    import dataclasses as dc

    from stereo_rig.core.config import ConfigError, load_section

    @dc.dataclass(frozen=True)
    class Mount:
        misalignment_sigma_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
        weights: tuple[float, ...] = ()
    with pytest.raises(ConfigError, match=r"\[dvl\]\.misalignment_sigma_deg: expected a list of 3, got 2"):
        load_section(Mount, {"misalignment_sigma_deg": [1, 2]}, "[dvl]")
    assert load_section(Mount, {"weights": [1, 2, 3, 4]}, "[dvl]").weights == (1.0, 2.0, 3.0, 4.0)


def test_a_section_that_is_not_a_table_and_a_file_that_is_not_text_are_named(tmp_path):
    """Found by fuzzing: `[capture] = 1` (a section given as a value) raised TypeError from dict(); a config file
    with a byte that is not UTF-8 raised UnicodeDecodeError."""
    import dataclasses as dc

    from stereo_rig.core.config import read_toml

    @dc.dataclass(frozen=True)
    class Capture:
        rate_hz: float = 5.0
    with pytest.raises(ConfigError, match=r"cfg.toml: \[capture\]: expected a table of keys, got 1"):
        load_section(Capture, 1, "cfg.toml: [capture]")
    path = tmp_path / "cfg.toml"
    path.write_bytes(b"[capture]\nrate_hz = 5.0 # \xe9\n")
    with pytest.raises(ConfigError, match="cfg.toml: not valid TOML: byte 26 is not UTF-8"):
        read_toml(path)
