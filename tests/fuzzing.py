"""The fuzzing harness of tests/test_fuzz_parsers.py: mutations of real bytes, the parsers' contract, a tally.

Contract of a parser of outside data, checked on every input by `run_parser`: it returns, or raises the project's
own error (a VisnavError subclass, or OSError for a file it cannot read); anything else (a KeyError, numpy's or
zlib's errors, a RecursionError...) is a violation, and so are running past a deadline (a SIGALRM interrupts a
hang) and a memory peak above a bound (tracemalloc). `keeps_good_records` checks the last clause: damage confined
to one record loses no other record.

Hypothesis profiles (HYPOTHESIS_PROFILE): ``ci`` (the default: few examples per test, derandomised, about a
minute for the whole fuzz module) and ``long`` (`make fuzz`: LONG_SCALE times as many, or FUZZ_SCALE times, random,
with the example database). With FUZZ_REPORT=path the tally (executions, outcomes, violations per parser) is written
there.
"""
from __future__ import annotations

import collections
import functools
import json
import os
import signal
import tracemalloc
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from stereo_rig.core.errors import VisnavError

SHARED_DATA = Path(__file__).resolve().parent.parent.parent / "shared" / "data"
LONG_SCALE = 50
DEADLINE_S = 5.0                     # a parser still running after this is hung
MEMORY_BASE_BYTES = 64 << 20         # allowed peak: this plus MEMORY_PER_BYTE times the input's size
MEMORY_PER_BYTE = 200

_QUIET = [HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.function_scoped_fixture,
          HealthCheck.filter_too_much, HealthCheck.large_base_example]
settings.register_profile("ci", deadline=None, derandomize=True, database=None, print_blob=True,
                          suppress_health_check=_QUIET)
settings.register_profile("long", deadline=None, print_blob=True, suppress_health_check=_QUIET)
PROFILE = os.environ.get("HYPOTHESIS_PROFILE", "ci")
settings.load_profile(PROFILE)
SCALE = int(os.environ.get("FUZZ_SCALE", LONG_SCALE if PROFILE == "long" else 1))   # examples x SCALE


def examples(n: int) -> settings:
    """Settings of a fuzz test: `n` examples in the ci profile, LONG_SCALE x n in the long one."""
    return settings(max_examples=n * SCALE)


# ------------------------------------------------------------------------------------------------------ the tally

class Tally:
    """Executions, outcomes (``ok`` or the error class) and contract violations of each parser."""

    def __init__(self):
        self.executions = collections.Counter()
        self.outcomes = collections.defaultdict(collections.Counter)
        self.violations = collections.defaultdict(set)

    def summary(self) -> dict:
        return {"profile": PROFILE, "executions": sum(self.executions.values()),
                "violations": sum(len(v) for v in self.violations.values()),
                "parsers": {name: {"executions": n, "outcomes": dict(self.outcomes[name]),
                                   "violations": sorted(self.violations[name])}
                            for name, n in sorted(self.executions.items())}}

    def write(self, path) -> None:
        from stereo_rig.core.jsonio import write_json
        write_json(self.summary(), path)


TALLY = Tally()


class Hang(BaseException):
    """Raised by the alarm inside a parser that ran past the deadline (a BaseException: no `except Exception`
    in a parser swallows it)."""


def _alarm(signum, frame):
    raise Hang()


def run_parser(name: str, parse, *args, size: int = 0):
    """`parse(*args)` under the contract (see the module text): its result, or the VisnavError / OSError it
    raised; `size` is the input's size in bytes, for the memory bound. A violation is recorded in the tally
    and fails the test."""
    TALLY.executions[name] += 1
    previous = signal.signal(signal.SIGALRM, _alarm)
    tracemalloc.start()
    problem = None
    try:
        signal.setitimer(signal.ITIMER_REAL, DEADLINE_S)
        result = parse(*args)
        outcome = "ok"
    except (VisnavError, OSError) as exc:
        result, outcome = exc, type(exc).__name__
    except Hang:
        problem, result = f"hang: still running after {DEADLINE_S} s", None
    except Exception as exc:  # noqa: BLE001 - the point: anything else is a finding
        problem, result = f"{type(exc).__name__} escaped: {str(exc)[:200]}", exc
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    limit = MEMORY_BASE_BYTES + MEMORY_PER_BYTE * size
    if problem is None and peak > limit:
        problem = f"memory: peak {peak >> 20} MiB for {size} input bytes"
    if problem is not None:
        TALLY.violations[name].add(problem.split(":")[0] + ": " + problem.split(":", 1)[1][:80])
        raise AssertionError(f"{name}: {problem}") from (result if isinstance(result, BaseException) else None)
    TALLY.outcomes[name][outcome] += 1
    return result


def run_file_parser(name: str, parse, path: Path, data: bytes, *args):
    """Writes `data` to `path` and runs `parse(path, *args)` under the contract."""
    path.write_bytes(data)
    return run_parser(name, parse, path, *args, size=len(data))


# ------------------------------------------------------------------------------------------------------ the seeds

def shared(relative: str) -> Path:
    """A file or folder of ../shared/data; skips the test when it is absent."""
    path = SHARED_DATA / relative
    if not path.exists():
        pytest.skip(f"real data absent: {path} not found (../shared/data)")
    return path


@functools.lru_cache(maxsize=None)
def seed_bytes(relative: str) -> bytes:
    return (SHARED_DATA / relative).read_bytes()


def seed_lines(relative: str) -> list[bytes]:
    """The lines of a real file, each with its line end."""
    shared(relative)
    return seed_bytes(relative).splitlines(keepends=True)


@st.composite
def window(draw, lines: list[bytes], size: int, header: int = 0) -> list[bytes]:
    """`header` first lines, then `size` consecutive lines from anywhere in the rest."""
    body = lines[header:]
    start = draw(st.integers(0, max(0, len(body) - size)))
    return lines[:header] + body[start:start + size]


# ------------------------------------------------------------------------------------------------------ mutations

TOKENS = [b"nan", b"NaN", b"inf", b"-inf", b"1e309", b"-0", b"0", b"-1", b"1e-320", b"9" * 40, b"\x00", b"\xff\xfe",
          b"\r", b"\n", b"\r\n", b",", b";", b"*", b"$", b"{", b"}", b"[", b"]", b'"', b":", b"null", b"true",
          b"BR", b"wrz,", b"=", b"#", "é".encode(), b"\x00\x00\x00\x18", b"\xff\xff\xff\xff"]


def _flip(draw, data: bytearray) -> bytearray:
    if data:
        i = draw(st.integers(0, len(data) - 1))
        data[i] ^= 1 << draw(st.integers(0, 7))
    return data


def _byte(draw, data: bytearray) -> bytearray:
    if data:
        data[draw(st.integers(0, len(data) - 1))] = draw(st.integers(0, 255))
    return data


def _truncate(draw, data: bytearray) -> bytearray:
    return data[:draw(st.integers(0, len(data)))]


def _insert(draw, data: bytearray) -> bytearray:
    i = draw(st.integers(0, len(data)))
    blob = draw(st.one_of(st.binary(min_size=1, max_size=32), st.sampled_from(TOKENS)))
    return data[:i] + blob + data[i:]


def _repeat(draw, data: bytearray) -> bytearray:
    """A stretch of the data written twice (a resent or replayed chunk)."""
    if not data:
        return data
    i = draw(st.integers(0, len(data) - 1))
    j = draw(st.integers(i + 1, min(len(data), i + 4096)))
    return data[:j] + data[i:j] + data[j:]


def _cut(draw, data: bytearray) -> bytearray:
    """A stretch of the data lost (a dropped chunk)."""
    if not data:
        return data
    i = draw(st.integers(0, len(data) - 1))
    j = draw(st.integers(i + 1, min(len(data), i + 512)))
    return data[:i] + data[j:]


def _lines(data: bytearray) -> list[bytes]:
    return bytes(data).splitlines(keepends=True)


def _line_op(draw, data: bytearray) -> bytearray:
    """A whole line duplicated, deleted, swapped with the next, or replaced by garbage."""
    lines = _lines(data)
    if not lines:
        return data
    i = draw(st.integers(0, len(lines) - 1))
    op = draw(st.sampled_from(["duplicate", "delete", "swap", "garbage"]))
    if op == "duplicate":
        lines.insert(i, lines[i])
    elif op == "delete":
        del lines[i]
    elif op == "swap" and i + 1 < len(lines):
        lines[i], lines[i + 1] = lines[i + 1], lines[i]
    elif op == "garbage":
        lines[i] = draw(st.binary(max_size=80)) + b"\n"
    return bytearray(b"".join(lines))


BYTE_MUTATIONS = (_flip, _flip, _byte, _truncate, _insert, _repeat, _cut)
LINE_MUTATIONS = BYTE_MUTATIONS + (_line_op, _line_op, _line_op)


@st.composite
def mutated(draw, seed: bytes, lines: bool = True, max_mutations: int = 4) -> bytes:
    """`seed` with one to `max_mutations` mutations: bit flips, random bytes, truncation, insertion (random bytes
    or tokens that parsers trip on), a stretch repeated or cut, and (text formats) lines duplicated, deleted,
    swapped or replaced."""
    data = bytearray(seed)
    for _ in range(draw(st.integers(1, max_mutations))):
        data = draw(st.sampled_from(LINE_MUTATIONS if lines else BYTE_MUTATIONS))(draw, data)
    return bytes(data)


@st.composite
def damaged_line(draw, line: bytes) -> bytes:
    """One line damaged in place (its bytes flipped, replaced, cut or extended), still one line (no line end
    added or removed), so the damage stays inside that record."""
    body = bytearray(line.rstrip(b"\r\n"))
    for _ in range(draw(st.integers(1, 3))):
        body = draw(st.sampled_from((_flip, _byte, _truncate, _insert)))(draw, body)
    body = body.replace(b"\r", b" ").replace(b"\n", b" ")
    return bytes(body) + b"\n"


@st.composite
def one_damaged_line(draw, lines: list[bytes], header: int = 0) -> tuple[int, list[bytes]]:
    """(k, lines with line k, not a header line, damaged in place)."""
    k = draw(st.integers(header, len(lines) - 1))
    return k, lines[:k] + [draw(damaged_line(lines[k]))] + lines[k + 1:]


def keeps_good_records(name: str, keys, path: Path, lines: list[bytes], k: int, damaged: list[bytes]) -> None:
    """The last clause of the contract: the records read from the file with line `k` damaged include every record
    read from it with line k left out. `keys(path)` is the set of the records read from a file, each identified by
    its content (not its position)."""
    baseline = run_file_parser(name, keys, path, b"".join(lines[:k] + lines[k + 1:]))
    got = run_file_parser(name, keys, path, b"".join(damaged))
    assert not isinstance(baseline, Exception), baseline
    if isinstance(got, Exception):
        lost = baseline
    else:
        lost = baseline - got
    if lost:
        TALLY.violations[name].add("good records lost around a damaged line")
    assert not lost, (f"{name}: damaging line {k + 1} ({damaged[k][:80]!r}) lost {len(lost)} of {len(baseline)} "
                      f"good records, e.g. {sorted(lost, key=repr)[:2]}")


# ------------------------------------------------------------------------------------------------------ TOML text

def toml_text(doc: dict) -> str:
    """A TOML document of nested dicts, lists, strings, numbers and booleans (no library writes TOML here).
    Floats that TOML cannot spell as literals are written nan / inf, as TOML 1.0 allows."""
    def value(v) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, float):
            return repr(v) if v == v and abs(v) != float("inf") else ("nan" if v != v else ("inf" if v > 0 else "-inf"))
        if isinstance(v, (int, str)):
            return json.dumps(v) if isinstance(v, str) else str(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{" + ", ".join(f"{json.dumps(k)} = {value(x)}" for k, x in v.items()) + "}"
        raise TypeError(f"no TOML for {v!r}")

    def table(prefix: str, d: dict) -> list[str]:
        out = [f"{json.dumps(k)} = {value(v)}" for k, v in d.items() if not isinstance(v, dict)]
        for k, v in d.items():
            if isinstance(v, dict):
                name = f"{prefix}.{json.dumps(k)}" if prefix else json.dumps(k)
                out += [f"[{name}]"] + table(name, v)
        return out

    return "\n".join(table("", doc)) + "\n"


def toml_scalars():
    """Values a TOML key may hold, of every type, for replacing a real value."""
    leaf = st.one_of(st.booleans(), st.integers(-10**12, 10**12), st.floats(allow_nan=True),
                     st.text(max_size=12), st.sampled_from([0, -1, 0.0, 1e300, "auto", ""]))
    return st.one_of(leaf, st.lists(leaf, max_size=5), st.dictionaries(st.text(max_size=6), leaf, max_size=3))


@st.composite
def edited_doc(draw, doc: dict) -> dict:
    """`doc` with one to three leaves replaced by a value of any type, removed, or a key added."""
    doc = json.loads(json.dumps(doc))
    for _ in range(draw(st.integers(1, 3))):
        table, path = doc, []
        while True:
            keys = sorted(table)
            if not keys:
                break
            key = draw(st.sampled_from(keys))
            if isinstance(table[key], dict) and draw(st.booleans()):
                table = table[key]
                path.append(key)
                continue
            op = draw(st.sampled_from(["replace", "replace", "delete", "add"]))
            if op == "replace":
                table[key] = draw(toml_scalars())
            elif op == "delete":
                del table[key]
            else:
                table[draw(st.text(min_size=1, max_size=10))] = draw(toml_scalars())
            break
    return doc


def print_summary(path) -> None:
    """The tally written by a run (FUZZ_REPORT), one line per parser."""
    doc = json.loads(Path(path).read_text())
    print(f"fuzzing ({doc['profile']} profile): {doc['executions']} executions, {doc['violations']} contract "
          "violations")
    for name, p in doc["parsers"].items():
        outcomes = ", ".join(f"{k} {v}" for k, v in sorted(p["outcomes"].items()))
        print(f"  {name}: {p['executions']} ({outcomes})" + "".join(f"\n    VIOLATION {v}" for v in p["violations"]))


if __name__ == "__main__":
    import sys
    print_summary(sys.argv[1])
