"""Fuzzing the configuration loaders with mutations of the shipped files.

A seeded mutator changes the shipped rig and protocol files (values to inf,
nan, booleans, huge or negative numbers, strings; keys deleted or
duplicated; alias bombs; deep nesting; NUL and control bytes; non-UTF-8;
truncation; oversize). Each mutant goes through the load paths that
``hapticlab devices check`` and ``hapticlab run`` use before any device is
built (:func:`hapticlab.rig.parse_rig`, :func:`parse_protocol`,
:func:`check_against_rig`). The property: it loads, or it raises a
:class:`ConfigError` naming the file and a line; never another exception,
never a hang (each case runs under an interval timer).
"""

from __future__ import annotations

import random
import re
import signal
import time
from pathlib import Path

import pytest

from hapticlab.config import ConfigError, load_yaml, parse_yaml
from hapticlab.protocols.limits import check_against_rig
from hapticlab.protocols.schema import parse_protocol
from hapticlab.rig import parse_rig

ROOT = Path(__file__).resolve().parents[1]
RIGS = sorted((ROOT / "devices").glob("*.yaml"))
PROTOCOLS = sorted((ROOT / "protocols").glob("*.yaml"))
CASES_PER_FILE = 45
CASE_BUDGET_S = 5.0
"""Wall time one case may take (a load takes milliseconds; the budget is for a busy machine)."""

BAD_NUMBERS = [".inf", "-.inf", ".nan", "true", "no", "1e300", "-1e300", "1" + "0" * 40,
               "99999999999999999999", "'12'", "text"]  # fmt: skip
"""Values that must be refused where a number is written."""
OTHER_VALUES = ["-1", "0", "-0.5", "1e6", "null", "[]", "{}", "2001-13-45", "[1, 2, 3]"]
"""Values that may be valid for some fields and must be handled for all."""

NUMBER = re.compile(r"(?<![\w.\-+])-?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?(?![\w.])")
KEY_LINE = re.compile(r"^(\s*)([A-Za-z_][\w]*):\s*(\S.*)?$")


class _Timeout(Exception):
    pass


def _alarm(signum, frame):  # noqa: ANN001 - signal handler
    raise _Timeout


def _code(line: str) -> str:
    """The line without its comment."""
    return line.split("#", 1)[0]


def _alias_bomb() -> str:
    rows = ["&a [1, 1, 1, 1, 1, 1, 1, 1, 1]"]
    for prev, name in zip("abcd", "bcde", strict=False):
        rows.append(f"&{name} [" + ", ".join([f"*{prev}"] * 9) + "]")
    return "[" + ", ".join(rows) + "]"


def mutate(text: str, rng: random.Random) -> tuple[str, str, bool]:
    """One mutation of ``text``: (mutant, description, must_fail)."""
    lines = text.split("\n")
    kind = rng.choice(
        ["number"] * 6 + ["value"] * 3 + ["delete", "duplicate", "bomb", "deep", "control",
                                           "truncate", "flip"]
    )  # fmt: skip
    if kind == "number":
        spots = [
            (i, m)
            for i, line in enumerate(lines)
            for m in NUMBER.finditer(_code(line))
        ]  # fmt: skip
        i, m = rng.choice(spots)
        line = lines[i]
        bad = rng.random() < 0.7
        new = rng.choice(BAD_NUMBERS if bad else OTHER_VALUES)
        before = line[: m.start()].rstrip()
        after = _code(line)[m.end() :].lstrip()
        whole = before[-1:] in (":", "[", ",", "{", "-") and after[:1] in ("", ",", "]", "}")
        lines[i] = line[: m.start()] + new + line[m.end() :]
        return "\n".join(lines), f"line {i + 1}: number -> {new}", bad and whole
    if kind == "value":
        spots = [i for i, line in enumerate(lines) if KEY_LINE.match(_code(line))]
        i = rng.choice(spots)
        m = KEY_LINE.match(_code(lines[i]))
        assert m is not None
        new = rng.choice(BAD_NUMBERS + OTHER_VALUES + ["&x [*x]", "*nothing", "!!python/none"])
        lines[i] = f"{m.group(1)}{m.group(2)}: {new}"
        return "\n".join(lines), f"line {i + 1}: value -> {new}", False
    if kind in ("delete", "duplicate"):
        spots = [i for i, line in enumerate(lines) if KEY_LINE.match(_code(line))]
        i = rng.choice(spots)
        if kind == "delete":
            del lines[i]
        else:
            lines.insert(i + 1, lines[i])
        return "\n".join(lines), f"line {i + 1}: {kind}", kind == "duplicate"
    if kind in ("bomb", "deep"):
        spots = [i for i, line in enumerate(lines) if KEY_LINE.match(_code(line))]
        i = rng.choice(spots)
        m = KEY_LINE.match(_code(lines[i]))
        assert m is not None
        n = rng.choice([40, 300, 20_000])
        new = _alias_bomb() if kind == "bomb" else "[" * n + "1" + "]" * n
        lines[i] = f"{m.group(1)}{m.group(2)}: {new}"
        return "\n".join(lines), f"line {i + 1}: {kind}", True
    if kind == "control":
        at = rng.randrange(len(text))
        char = rng.choice(["\x00", "\x01", "\x07", "\x1b", "\x7f", "\ufffe"])
        return text[:at] + char + text[at:], f"{char!r} at {at}", True
    if kind == "truncate":
        at = rng.randrange(len(text))
        return text[:at], f"truncated at {at}", False
    at = rng.randrange(len(text))
    flipped = chr(ord(text[at]) ^ (1 << rng.randrange(7)))
    return text[:at] + flipped + text[at + 1 :], f"bit flip at {at}", False


def _reference_rig():
    return parse_rig(load_yaml(ROOT / "devices" / "simulated.yaml"))[0]


def _reference_protocol():
    return parse_protocol((ROOT / "protocols" / "small.yaml").read_text(), "small.yaml")


def load_rig_text(text: str, file: str) -> None:
    """The rig-file path of ``devices check`` and ``run`` (validation, no device built)."""
    spec = parse_rig(parse_yaml(text, file))[0]
    check_against_rig(_PROTOCOL, spec, rig_file=file)


def load_protocol_text(text: str, file: str) -> None:
    """The protocol-file path of ``run``: schema, relations, limits of the rig."""
    check_against_rig(parse_protocol(text, file), _RIG, rig_file="simulated.yaml")


_RIG = _reference_rig()
_PROTOCOL = _reference_protocol()


def run_case(load, text: str, file: str) -> ConfigError | None:  # noqa: ANN001
    """Run ``load`` under the time budget; the ConfigError it raised, None if it loaded."""
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, CASE_BUDGET_S)
    try:
        load(text, file)
    except ConfigError as exc:
        return exc
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    return None


@pytest.mark.skipif(not hasattr(signal, "setitimer"), reason="needs signal.setitimer (POSIX)")
@pytest.mark.parametrize("path", RIGS + PROTOCOLS, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_mutants_load_or_fail_cleanly(path: Path):
    load = load_rig_text if path.parent.name == "devices" else load_protocol_text
    text = path.read_text()
    rng = random.Random(f"hapticlab-config-fuzz:{path.name}")
    file = f"mutant-{path.name}"
    problems: list[str] = []
    for _ in range(CASES_PER_FILE):
        mutant, what, must_fail = mutate(text, rng)
        start = time.perf_counter()
        try:
            err = run_case(load, mutant, file)
        except _Timeout:
            problems.append(f"{what}: no answer within {CASE_BUDGET_S} s")
            continue
        except Exception as exc:  # noqa: BLE001 - the property under test
            problems.append(f"{what}: {type(exc).__name__}: {exc}"[:300])
            continue
        elapsed = time.perf_counter() - start
        if err is None:
            if must_fail:
                problems.append(f"{what}: accepted")
            continue
        first = str(err).split("\n")[0]
        # a protocol beyond the rig's limits is an error of the protocol naming the rig file
        if file not in first:
            problems.append(f"{what}: message does not name the file: {first}")
        if err.line is None:
            problems.append(f"{what}: no line: {first}")
        assert elapsed < CASE_BUDGET_S
    assert not problems, "\n".join(problems)


def test_non_utf8_and_oversize_files(tmp_path):
    bad = tmp_path / "latin1.yaml"
    bad.write_bytes(b"rig: x\n# caf\xe9\nrate_hz: 1000\n")
    with pytest.raises(ConfigError, match=r"latin1.yaml:2: not UTF-8") as info:
        load_yaml(bad)
    assert info.value.line == 2
    big = tmp_path / "big.yaml"
    big.write_text("rig: x\n" + "# padding\n" * 200_000)
    with pytest.raises(ConfigError, match="larger than"):
        load_yaml(big)
