"""Targeted tests: the YAML loader's bounds and the physical ranges of rig and protocol fields.

Each case is one of the findings of fuzzing the shipped files: a hang, a
traceback, or a value accepted that must not be. Every one must now be a
:class:`ConfigError` naming the file, the line and the field, raised when the
file is loaded (before any device is built), so that ``devices check`` and
``run`` refuse the same files.
"""

from __future__ import annotations

import re
import time
from pathlib import Path

import pytest

from hapticlab.config import ConfigError, parse_yaml
from hapticlab.config.yaml_source import MAX_DEPTH, MAX_NODES
from hapticlab.protocols.schema import parse_protocol
from hapticlab.rig import Rig, parse_rig

ROOT = Path(__file__).resolve().parents[1]
SIMULATED = (ROOT / "devices" / "simulated.yaml").read_text()
EMULATED = (ROOT / "devices" / "emulated.yaml").read_text()
EXPERIMENT = (ROOT / "protocols" / "experiment.yaml").read_text()


def _line(text: str, needle: str) -> int:
    return next(i for i, line in enumerate(text.splitlines(), 1) if needle in line)


def _sub(text: str, pattern: str, new: str) -> str:
    out, n = re.subn(pattern, new, text, count=1, flags=re.M)
    assert n == 1, pattern
    return out


def _error(fn, *args) -> ConfigError:  # noqa: ANN001
    start = time.perf_counter()
    with pytest.raises(ConfigError) as info:
        fn(*args)
    assert time.perf_counter() - start < 10.0  # generous: a hang took minutes
    return info.value


# ---------------------------------------------------------------------------- YAML loader
BILLION_LAUGHS = "\n".join(
    ["rig: x", 'a: &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    + [
        f"{n}: &{n} [" + ", ".join([f"*{p}"] * 9) + "]"
        for p, n in zip("abcdefgh", "bcdefghi", strict=False)
    ]
)


def test_billion_laughs_is_refused_at_the_alias_that_overflows():
    err = _error(parse_yaml, BILLION_LAUGHS, "bomb.yaml")
    assert err.file == "bomb.yaml" and err.line is not None and err.line <= 6
    assert f"more than {MAX_NODES} values" in err.problem


def test_an_alias_repeated_in_a_list_is_refused():
    big = "[" + ", ".join(["1"] * 1000) + "]"
    text = f"rig: x\nbase: &b {big}\nmany: [" + ", ".join(["*b"] * 30) + "]\n"
    err = _error(parse_yaml, text, "r.yaml")
    assert err.line == 3


def test_a_recursive_alias_is_refused():
    err = _error(parse_yaml, "rig: x\nloop: &x [1, *x]\n", "r.yaml")
    assert err.line == 2 and "contains it" in err.problem


def test_merge_keys_and_small_aliases_still_load():
    src = parse_yaml("base: &b {a: 1, b: 2}\nuse:\n  <<: *b\n  b: 3\nlist: [*b, *b]\n")
    assert src.data["use"] == {"a": 1, "b": 3} and src.data["list"] == [{"a": 1, "b": 2}] * 2


@pytest.mark.parametrize("deep", ["[" * 5000 + "]" * 5000, "{a: " * 200 + "1" + "}" * 200])
def test_deep_nesting_is_refused_with_its_line(deep):
    err = _error(parse_yaml, f"rig: x\nvalue: {deep}\n", "r.yaml")
    assert err.line == 2 and f"more than {MAX_DEPTH} levels" in err.problem


@pytest.mark.parametrize("char", ["\x00", "\x01", "\x1b", "\x7f"])
def test_control_characters_are_refused_with_their_line(char):
    err = _error(parse_yaml, f"rig: x\nrate_hz: 10{char}00\n", "r.yaml")
    assert err.line == 2 and err.column == 12 and "control character" in err.problem


def test_huge_integers_are_refused():
    err = _error(parse_protocol, _sub(EXPERIMENT, r"T_p1: 0\.160", "T_p1: " + "9" * 5000), "p")
    assert err.line == _line(EXPERIMENT, "T_p1: 0.160") and "digits" in err.problem
    err = _error(parse_yaml, "rig: x\nseed: 99999999999999999999\n", "r.yaml")
    assert err.line == 2 and err.field == "seed" and "out of range" in err.problem


@pytest.mark.parametrize("value", [".inf", "-.inf", ".nan", "1e400"])
def test_non_finite_numbers_are_refused_anywhere(value):
    err = _error(parse_yaml, f"rig: x\nextra:\n  deep: [1, {value}]\n", "r.yaml")
    assert err.line == 3 and err.field == "extra.deep.1" and "finite" in err.problem


def test_a_bad_date_is_a_yaml_error_with_its_line():
    err = _error(parse_yaml, "rig: x\nwhen: 2001-13-45\n", "r.yaml")
    assert err.line == 2


# ---------------------------------------------------------------------------- rig files
RIG_CASES = [
    # (pattern in simulated.yaml, replacement, field, words of the problem)
    (r"M_adm: \[5\.0, 5\.0\]", "M_adm: [true, 5.0]", "apparatus.M_adm.0", "not a boolean"),
    (r"M_adm: \[5\.0, 5\.0\]", "M_adm: [1e300, 5.0]", "apparatus.M_adm.0", "less than"),
    (r"M_adm: \[5\.0, 5\.0\]", "M_adm: [.nan, 5.0]", "apparatus.M_adm.0", "finite"),
    (r"D_adm: \[20\.0, 20\.0\]", "D_adm: [20.0, .inf]", "apparatus.D_adm.1", "finite"),
    (r"D_adm: \[20\.0, 20\.0\]", "D_adm: [20.0, 1e9]", "apparatus.D_adm.1", "less than"),
    (r"M_handle: \[0\.25, 0\.25\]", "M_handle: [.inf, 0.25]", "apparatus.M_handle.0", "finite"),
    (r"workspace: .*$", "workspace: [[-.inf, 0.2], [-0.2, 0.2]]", "apparatus.workspace.0.0", ""),
    (r"workspace: .*$", "workspace: [[-0.2, 9.0], [-0.2, 0.2]]", "apparatus.workspace.0.1", ""),
    (r"force_limit: 100\.0", "force_limit: .inf", "safety.force_limit", "finite"),
    (r"force_limit: 100\.0", "force_limit: 501", "safety.force_limit", "less than"),
    (r"force_limit: 100\.0", "force_limit: yes", "safety.force_limit", "not a boolean"),
    (r"speed_limit: 0\.25", "speed_limit: 1e9", "safety.speed_limit", "less than"),
    (r"admittance_speed_limit: 1\.0", "admittance_speed_limit: 100", "safety", "less than"),
    (r"stale_after_s: 0\.01", "stale_after_s: 1e9", "safety.stale_after_s", "less than"),
    (r"hold_s: 0\.2", "hold_s: 86400", "safety.hold_s", "less than"),
    (r"^rate_hz: 4000", "rate_hz: 1e9", "rate_hz", "less than"),
    (r"physics_rate_hz: 4000", "physics_rate_hz: 1e12", "simulation.physics_rate_hz", "less"),
    (r"physics_rate_hz: 4000", "physics_rate_hz: .inf", "simulation.physics_rate_hz", "finite"),
    (r"seed: 0", "seed: true", "simulation.seed", "not a boolean"),
    (r"travel: \[-0\.2, 0\.2\]  ", "travel: [-0.2, .inf]  ", "devices.stage_x1.travel.1", ""),
    (r"travel: \[-0\.2, 0\.2\]  ", "travel: [-0.2, 1e6]  ", "devices.stage_x1.travel.1", ""),
    (r"axis: 0, encoder_resolution: 1\.0e-6", "axis: false, encoder_resolution: 1.0e-6",
     "devices.stage_x1.options.axis", "not a boolean"),
    (r"axis: 0, encoder_resolution: 1\.0e-6", "axis: 0, encoder_resolution: 1e200",
     "devices.stage_x1.options.encoder_resolution", "less than"),
    (r"rate_hz: 4000, noise_force", "rate_hz: 1e300, noise_force",
     "devices.force.options.rate_hz", "less than"),
]  # fmt: skip


@pytest.mark.parametrize(("pattern", "new", "field", "words"), RIG_CASES)
def test_rig_values_out_of_range_are_refused_at_load(pattern, new, field, words):
    text = _sub(SIMULATED, pattern, new)
    line = _line(text, new.strip())
    for load in (lambda: parse_rig(parse_yaml(text, "rig.yaml")), lambda: Rig.from_text(text)):
        err = _error(load)
        assert err.line == line, str(err)
        assert err.field.startswith(field) and words in err.problem, str(err)


@pytest.mark.parametrize(
    ("new", "words"),
    [("counts_per_metre: true", "not a boolean"), ("counts_per_metre: 1e300", "less than"),
     ("counts_per_metre: .nan", "finite")],
)  # fmt: skip
def test_can_drive_options_are_refused_at_load(new, words):
    text = _sub(EMULATED, r"counts_per_metre: 1\.0e6", new)
    err = _error(lambda: parse_rig(parse_yaml(text, "emulated.yaml")))
    assert err.line == _line(text, new) and err.field.endswith("counts_per_metre")
    assert words in err.problem


# ---------------------------------------------------------------------------- protocol files
PROTOCOL_CASES = [
    (r"angles_deg: \[15, 30,", "angles_deg: [true, 30,", "static.angles_deg.0", "not a boolean"),
    (r"settle: 0\.5", "settle: 1e9", "static.settle", "less than"),
    (r"trials_per_block: 60", "trials_per_block: 1e6", "dynamic.trials_per_block", "integer"),
    (r"trials_per_block: 60", "trials_per_block: 20000", "dynamic.trials_per_block", "less"),
    (r"max_duration: 4\.0", "max_duration: 1e9", "dynamic.max_duration", "less than"),
    (r"T_p1: 0\.070", "T_p1: 1e300", "dynamic.perturbation.T_p1", "less than"),
    (r"T_p1: 0\.070", "T_p1: false", "dynamic.perturbation.T_p1", "not a boolean"),
]  # fmt: skip


@pytest.mark.parametrize(("pattern", "new", "field", "words"), PROTOCOL_CASES)
def test_protocol_values_out_of_range_are_refused(pattern, new, field, words):
    text = _sub(EXPERIMENT, pattern, new)
    err = _error(parse_protocol, text, "experiment.yaml")
    assert err.line == _line(text, new) and err.field == field and words in err.problem, str(err)


def test_options_checked_against_the_rig_at_load_before_anything_is_built():
    """A backend's cross-section check (``check_in_rig``) runs in parse_rig, the path of
    ``devices check``: the simulated sensor's rate must divide the physics rate."""
    text = _sub(SIMULATED, r"rate_hz: 4000, noise_force", "rate_hz: 3000, noise_force")
    err = _error(lambda: parse_rig(parse_yaml(text, "rig.yaml")))
    assert err.line == _line(text, "rate_hz: 3000") and err.field == "devices.force.options"
    assert "must divide the physics rate" in err.problem
