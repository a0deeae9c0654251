"""Typed configuration sections read from TOML files.

A section is a frozen dataclass whose fields carry the defaults. `load_section`
fills one from a mapping and rejects unknown keys and values of the wrong type,
naming the file and the dotted key, so a typo in `configs/*.toml` is an error,
not a silently ignored setting.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import tomllib
import typing
from pathlib import Path

from stereo_rig.core.errors import VisnavError


class ConfigError(VisnavError):
    """A configuration file or value that cannot be used; the message names the key."""


def read_toml(path: str | Path) -> dict:
    """The parsed TOML document at `path`, with a clear error for a missing or malformed file."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such configuration file") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    except UnicodeDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: byte {e.start} is not UTF-8 text") from None


def _check_value(value, kind, where: str):
    """`value` converted to the field type `kind`, or ConfigError naming `where`."""
    origin = typing.get_origin(kind)
    if origin is typing.Literal:
        if value not in typing.get_args(kind):
            raise ConfigError(f"{where}: {value!r} is not one of {list(typing.get_args(kind))}")
        return value
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        args = typing.get_args(kind)
        fixed = origin is tuple and args and args[-1] is not Ellipsis
        if fixed and len(value) != len(args):
            raise ConfigError(f"{where}: expected a list of {len(args)}, got {len(value)}: {value!r}")
        items = args if fixed else [args[0] if args else typing.Any] * len(value)
        return tuple(_check_value(v, item, f"{where}[{i}]") for i, (v, item) in enumerate(zip(value, items)))
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if kind in (bool, str):
        if not isinstance(value, kind):
            raise ConfigError(f"{where}: expected {kind.__name__}, got {value!r}")
        return value
    return value


def load_section(cls, values: dict | None, where: str = ""):
    """An instance of dataclass `cls` from `values`, defaults for absent keys.

    `where` prefixes error messages (for example ``"configs/stereo.toml: [propagation]"``).
    Each field's `metadata` may hold ``check``: a predicate, with ``why`` saying what it wants.
    A field whose type is itself a section dataclass is read from a sub-table (``[propagation.harris]``).
    """
    if values is not None and not isinstance(values, dict):
        raise ConfigError(f"{where}: expected a table of keys, got {values!r}")
    values = dict(values or {})
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown key {unknown[0]!r} (known: {', '.join(sorted(fields))})")
    kwargs = {}
    for name, value in values.items():
        key = f"{where}.{name}" if where else name
        if dataclasses.is_dataclass(hints[name]):  # a sub-table, itself a section
            if not isinstance(value, dict):
                raise ConfigError(f"{key}: expected a table, got {value!r}")
            kwargs[name] = load_section(hints[name], value, key)
            continue
        checked = _check_value(value, hints[name], key)
        check = fields[name].metadata.get("check")
        if check is not None and not check(checked):
            raise ConfigError(f"{key}: {value!r} is out of range ({fields[name].metadata.get('why', 'invalid')})")
        kwargs[name] = checked
    obj = cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if validate is not None:
        validate(where)
    return obj


@dataclasses.dataclass(frozen=True)
class Range:
    """The bounds of a number (a config field, a command-line value, a function argument).

    Calling it tests a value (the `check` of `field`); `check` raises an error naming the value;
    `arg_type` makes an argparse `type=` from it. Open ends exclude the bound itself.
    """
    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False
    hi_open: bool = False

    def __call__(self, value) -> bool:
        above = value > self.lo if self.lo_open else value >= self.lo
        below = value < self.hi if self.hi_open else value <= self.hi
        return bool(above and below)

    def __str__(self) -> str:
        if (self.lo, self.hi) == (-math.inf, math.inf):
            return "a finite number" if self.lo_open and self.hi_open else "a number"
        if (self.lo, self.hi, self.hi_open) == (0, math.inf, False):
            return "positive" if self.lo_open else "non-negative"
        if self.hi == math.inf:
            return f"{'>' if self.lo_open else '>='} {self.lo:g}"
        if self.lo == -math.inf:
            return f"{'<' if self.hi_open else '<='} {self.hi:g}"
        return f"in {'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}{')' if self.hi_open else ']'}"

    def check(self, value, where: str, error: type[Exception] = ConfigError):
        """`value` if within the bounds, else `error` saying that `where` must be within them."""
        if not self(value):
            raise error(f"{where} must be {self}, got {value}")
        return value

    def arg_type(self, kind: type = float):
        """An argparse `type=`: the text as `kind` (int or float) within the bounds."""
        def parse(text: str):
            try:
                value = kind(text)
            except ValueError:
                raise argparse.ArgumentTypeError(f"{text!r} is not {'an integer' if kind is int else 'a number'}") from None
            if not self(value):
                raise argparse.ArgumentTypeError(f"{text!r} is not {self}")
            return value
        return parse


positive = Range(0, lo_open=True)
non_negative = Range(0)
fraction = Range(0, 1, hi_open=True)
count = Range(1)                  # a number of things: at least one
finite = Range(-math.inf, math.inf, lo_open=True, hi_open=True)   # not NaN or infinite


def field(default, check=None, why: str = ""):
    """A dataclass field with a default and an optional range check used by `load_section`.

    `check` is a predicate, a `Range` most often; `why` says what it wants (a Range says it itself).
    """
    if check is None:
        return dataclasses.field(default=default)
    return dataclasses.field(default=default, metadata={"check": check, "why": why or str(check)})
