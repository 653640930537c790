"""Protocol files: the paper's defaults, line-accurate errors, checks against the rig."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pytest

from hapticlab import design as paper
from hapticlab.config import ConfigError, parse_yaml
from hapticlab.protocols.limits import check_against_rig
from hapticlab.protocols.schema import (
    DynamicTask,
    ProtocolSpec,
    StaticPerturbation,
    StaticTask,
    load_protocol,
    parse_protocol,
)
from hapticlab.rig import DEFAULT_RIG, parse_rig

PROTOCOLS = Path(__file__).resolve().parents[1] / "protocols"


def _line(text: str, needle: str) -> int:
    """1-based line of the only line of ``text`` containing ``needle``."""
    lines = [i for i, line in enumerate(text.splitlines(), 1) if needle in line]
    assert len(lines) == 1, (needle, lines)
    return lines[0]


def _write(tmp_path: Path, text: str, name: str = "bad.yaml") -> tuple[Path, str]:
    text = textwrap.dedent(text).lstrip("\n")
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path, text


def _fails(tmp_path: Path, text: str) -> tuple[ConfigError, str, Path]:
    path, text = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_protocol(path)
    return info.value, text, path


def _rig(text: str | None = None, **replace: str):
    """The simulated rig's spec, with text replacements ``old=new`` (keys are field names)."""
    text = DEFAULT_RIG.read_text(encoding="utf-8") if text is None else text
    for field, new in replace.items():
        old = next(line for line in text.splitlines() if line.strip().startswith(f"{field}:"))
        text = text.replace(old, f"  {field}: {new}")
    spec, *_ = parse_rig(parse_yaml(text, "lab.yaml"))
    return spec


# ---------------------------------------------------------------------------- defaults
@pytest.mark.parametrize("name", ["static", "dynamic", "experiment"])
def test_default_files_hold_every_field_with_the_paper_value(name):
    loaded = load_protocol(PROTOCOLS / f"{name}.yaml")
    spec = loaded.spec
    assert loaded.path == PROTOCOLS / f"{name}.yaml"
    assert loaded.text == (PROTOCOLS / f"{name}.yaml").read_text(encoding="utf-8")
    assert loaded.name == name == spec.protocol
    assert spec.seed is None
    expected_tasks = {"static": ["static"], "dynamic": ["dynamic"]}.get(name, ["static", "dynamic"])
    assert spec.tasks == expected_tasks
    for task in ("static", "dynamic"):
        section = getattr(spec, task)
        if task not in expected_tasks:
            assert section is None
            continue
        assert section == (StaticTask() if task == "static" else DynamicTask())
        # every field is written out in the file
        for field in type(section).model_fields:
            assert (task, field) in loaded.source.marks, (task, field)
        for field in type(section.perturbation).model_fields:
            assert (task, "perturbation", field) in loaded.source.marks
    for field in ProtocolSpec.model_fields:
        if field in ("static", "dynamic") and field not in expected_tasks:
            continue
        assert (field,) in loaded.source.marks, field


def test_defaults_are_the_paper_numbers():
    spec = load_protocol(PROTOCOLS / "experiment.yaml").spec
    s, d = spec.static, spec.dynamic
    np.testing.assert_allclose(s.posture_array, paper.STATIC_POSTURES)
    np.testing.assert_array_equal(s.angles_rad, paper.perturbation_angles())
    assert s.angles_deg == [15.0 * k for k in range(1, 25) if k % 6]
    assert s.perturbation.amplitude == paper.STATIC_AMPLITUDE == 0.008
    assert s.perturbation.T_p1 == paper.STATIC_T_P1
    assert s.perturbation.T_p2 == pytest.approx(0.240)
    assert s.perturbation.T_pert == pytest.approx(0.400)
    assert s.random_wait == paper.STATIC_T_RANDOM
    assert (s.settle, s.record_after, s.repeats) == (0.5, 1.0, 1)
    assert s.n_trials == 100
    np.testing.assert_allclose(d.start, paper.DYNAMIC_START)
    np.testing.assert_allclose(d.goal, paper.DYNAMIC_GOAL)
    assert d.trigger_x2 == paper.DYNAMIC_TRIGGER_X2
    assert d.perturbation.amplitude == paper.DYNAMIC_A_PERT
    assert d.perturbation.T_p1 == paper.DYNAMIC_T_P1
    assert d.perturbation.T_pert == pytest.approx(0.175)
    np.testing.assert_array_equal(d.angles_rad, paper.perturbation_angles())
    assert (d.blocks, d.trials_per_block, d.perturbed_per_block) == (3, 60, 20)
    assert (d.n_trials, d.n_perturbed) == (180, 60)
    assert d.movement_duration == paper.DYNAMIC_T_MOV
    assert (d.beep_at, d.max_duration) == (2.0, 4.0)
    assert (d.goal_radius, d.goal_hold, d.start_tolerance) == (0.01, 0.2, 0.01)
    assert d.wait_at_start == (0.5, 1.5)
    assert d.record_after_goal == 0.5
    assert d.hide_cursor_during_perturbation is True
    assert d.pause_between_blocks is True


def test_experiment_is_static_then_the_dynamic_blocks():
    experiment = load_protocol(PROTOCOLS / "experiment.yaml").spec
    assert experiment.static == load_protocol(PROTOCOLS / "static.yaml").spec.static
    assert experiment.dynamic == load_protocol(PROTOCOLS / "dynamic.yaml").spec.dynamic


def test_minimal_file_takes_the_defaults_and_models_are_frozen():
    loaded = parse_protocol("protocol: mini\ntasks: [dynamic]\ndynamic: {}\n")
    assert loaded.path is None
    assert loaded.spec.dynamic == DynamicTask()
    with pytest.raises(ValueError):
        loaded.spec.dynamic.blocks = 2  # type: ignore[misc]


def test_stored_text_parses_to_the_same_protocol():
    loaded = load_protocol(PROTOCOLS / "experiment.yaml")
    again = parse_protocol(loaded.text, "session.h5:/protocol")
    assert again.spec == loaded.spec


# ---------------------------------------------------------------------------- schema errors
def test_unknown_field_names_file_line_field_and_allowed(tmp_path):
    err, text, path = _fails(
        tmp_path,
        """
        protocol: x
        tasks: [static]
        static:
          perturbation:
            amplitud: 0.01
        """,
    )
    assert err.file == str(path)
    assert err.line == _line(text, "amplitud")
    assert err.field == "static.perturbation.amplitud"
    assert "unknown field" in str(err)
    assert set(err.allowed) == set(StaticPerturbation.model_fields)
    assert str(err).startswith(f"{path}:{err.line}: static.perturbation.amplitud: unknown field")


def test_wrong_type(tmp_path):
    err, text, path = _fails(
        tmp_path,
        """
        protocol: x
        tasks: [dynamic]
        dynamic:
          blocks: three
        """,
    )
    assert (err.line, err.field) == (_line(text, "blocks"), "dynamic.blocks")
    assert str(err).startswith(f"{path}:{err.line}: dynamic.blocks: ")
    assert "integer" in err.problem


def test_wrong_type_of_a_posture_item(tmp_path):
    err, text, _ = _fails(
        tmp_path,
        """
        protocol: x
        tasks: [static]
        static:
          postures:
            - [0.0, 0.35]
            - [0.0, lots]
        """,
    )
    assert err.field == "static.postures.1.1"
    assert err.line == _line(text, "lots")


def test_bad_task_literal_lists_allowed_values(tmp_path):
    err, text, path = _fails(
        tmp_path,
        """
        protocol: x
        tasks:
          - static
          - dynamics
        static: {}
        """,
    )
    assert (err.line, err.field) == (_line(text, "dynamics"), "tasks.1")
    assert err.allowed == ("'static'", "'dynamic'")
    assert str(err) == (
        f"{path}:{err.line}: tasks.1: invalid value 'dynamics' (allowed: 'static', 'dynamic')"
    )


@pytest.mark.parametrize(
    "body, needle, field",
    [
        ("static:\n  random_wait: [3.0, 1.0]\n", "random_wait", "static.random_wait"),
        ("static:\n  repeats: 0\n", "repeats", "static.repeats"),
        ("static:\n  perturbation: {amplitude: -0.01}\n", "amplitude", "static.perturbation"),
        ("static:\n  angles_deg: [15, 30, 375]\n", "angles_deg", "static.angles_deg"),
        ("static:\n  postures: []\n", "postures", "static.postures"),
    ],
)
def test_field_range_errors(tmp_path, body, needle, field):
    err, text, _ = _fails(tmp_path, "protocol: x\ntasks: [static]\n" + body)
    assert err.field.startswith(field)
    assert err.line == _line(text, needle)


def test_missing_name_and_empty_tasks(tmp_path):
    err, _, _ = _fails(tmp_path, "tasks: [static]\nstatic: {}\n")
    assert err.field == "protocol" and "missing" in err.problem
    err, text, _ = _fails(tmp_path, "protocol: x\ntasks: []\n")
    assert (err.field, err.line) == ("tasks", _line(text, "tasks"))


# ---------------------------------------------------------------------------- cross-field errors
def test_trigger_outside_the_movement(tmp_path):
    err, text, path = _fails(
        tmp_path,
        """
        protocol: x
        tasks: [dynamic]
        dynamic:
          start: [0.0, 0.30]
          goal: [0.0, 0.55]
          trigger_x2: 0.60
        """,
    )
    assert (err.line, err.field) == (_line(text, "trigger_x2"), "dynamic.trigger_x2")
    assert str(err).startswith(f"{path}:{err.line}: dynamic.trigger_x2: must lie strictly between")


def test_default_trigger_outside_a_shorter_movement_points_at_the_goal(tmp_path):
    err, text, _ = _fails(
        tmp_path,
        """
        protocol: x
        tasks: [dynamic]
        dynamic:
          goal: [0.0, 0.38]
        """,
    )
    assert err.field == "dynamic.trigger_x2"
    assert err.line == _line(text, "goal")


def test_trigger_at_the_start_is_outside(tmp_path):
    err, _, _ = _fails(tmp_path, "protocol: x\ntasks: [dynamic]\ndynamic: {trigger_x2: 0.30}\n")
    assert err.field == "dynamic.trigger_x2"


def test_record_after_shorter_than_the_perturbation(tmp_path):
    err, text, path = _fails(
        tmp_path,
        """
        protocol: x
        tasks: [static]
        static:
          perturbation:
            T_p1: 0.160
          record_after: 0.3
        """,
    )
    assert (err.line, err.field) == (_line(text, "record_after"), "static.record_after")
    assert "T_pert" in err.problem and "0.4" in err.problem
    assert str(err).startswith(f"{path}:{err.line}: static.record_after: ")


def test_longer_perturbation_than_the_default_recording_points_at_T_p1(tmp_path):
    err, text, _ = _fails(
        tmp_path, "protocol: x\ntasks: [static]\nstatic:\n  perturbation:\n    T_p1: 0.5\n"
    )
    assert err.field == "static.record_after"
    assert err.line == _line(text, "T_p1")


@pytest.mark.parametrize(
    "text, field, needle",
    [
        ("protocol: x\ntasks: [static, dynamic]\nstatic: {}\n", "tasks.1", "tasks"),
        ("protocol: x\ntasks: [static]\nstatic: {}\ndynamic: {}\n", "dynamic", "dynamic:"),
        ("protocol: x\ntasks: [static, static]\nstatic: {}\n", "tasks.1", "tasks"),
        ("protocol: x\ntasks: [dynamic]\nstatic:\ndynamic:\n", "tasks.0", "tasks"),
    ],
)
def test_tasks_and_sections_must_match(tmp_path, text, field, needle):
    err, text, _ = _fails(tmp_path, text)
    assert (err.field, err.line) == (field, _line(text, needle))


def test_perturbed_trials_must_divide_into_the_angles(tmp_path):
    err, text, _ = _fails(
        tmp_path,
        """
        protocol: x
        tasks: [dynamic]
        dynamic:
          blocks: 3
          perturbed_per_block: 15
        """,
    )
    assert (err.field, err.line) == ("dynamic.perturbed_per_block", _line(text, "perturbed"))
    assert "multiple" in err.problem and "45" in err.problem


def test_more_perturbed_than_trials(tmp_path):
    err, text, _ = _fails(
        tmp_path,
        "protocol: x\ntasks: [dynamic]\ndynamic:\n  trials_per_block: 10\n",
    )
    assert err.field == "dynamic.perturbed_per_block"
    assert err.line == _line(text, "trials_per_block")


def test_max_duration_must_exceed_the_movement_duration(tmp_path):
    err, text, _ = _fails(
        tmp_path, "protocol: x\ntasks: [dynamic]\ndynamic:\n  max_duration: 1.5\n"
    )
    assert (err.field, err.line) == ("dynamic.max_duration", _line(text, "max_duration"))


# ---------------------------------------------------------------------------- rig checks
def test_default_protocols_fit_the_simulated_rig():
    rig = _rig()
    for name in ("static", "dynamic", "experiment"):
        check_against_rig(load_protocol(PROTOCOLS / f"{name}.yaml"), rig)


def test_posture_outside_the_workspace(tmp_path):
    path, text = _write(
        tmp_path,
        """
        protocol: x
        tasks: [static]
        static:
          postures:
            - [0.0, 0.35]
            - [0.0, 0.45]
            - [0.0, 0.70]
        """,
    )
    loaded = load_protocol(path)
    with pytest.raises(ConfigError) as info:
        check_against_rig(loaded, _rig(), rig_file="lab.yaml")
    err = info.value
    assert (err.field, err.line) == ("static.postures.2", _line(text, "0.70"))
    assert str(err).startswith(f"{path}:{err.line}: static.postures.2: ")
    assert "workspace" in err.problem and "lab.yaml" in err.problem
    assert "shoulder_fallback" in err.problem


def test_perturbation_leaving_the_workspace(tmp_path):
    # x2 = 0.645 - 0.45 = 0.195 m; the 8 mm perturbation at 75 deg reaches 0.2027 m
    path, text = _write(
        tmp_path, "protocol: x\ntasks: [static]\nstatic:\n  postures:\n    - [0.0, 0.645]\n"
    )
    with pytest.raises(ConfigError) as info:
        check_against_rig(load_protocol(path), _rig())
    err = info.value
    assert (err.field, err.line) == ("static.postures.0", _line(text, "0.645"))
    assert "perturbation" in err.problem


def test_measured_shoulder_is_used_when_given():
    loaded = load_protocol(PROTOCOLS / "experiment.yaml")
    rig = _rig()
    check_against_rig(loaded, rig, shoulder=(0.0, -0.45))
    with pytest.raises(ConfigError) as info:  # P3 at x2 = 0.55 - 0.30 = 0.25 m
        check_against_rig(loaded, rig, shoulder=(0.0, -0.30))
    assert info.value.field == "static.postures.2"
    assert "measured" in info.value.problem
    with pytest.raises(ConfigError) as info:  # the reach starts at x2 = 0.30 - 0.55 = -0.25 m
        check_against_rig(load_protocol(PROTOCOLS / "dynamic.yaml"), rig, shoulder=(0.0, -0.55))
    assert info.value.field == "dynamic.start"


def test_amplitude_above_the_force_limit():
    loaded = load_protocol(PROTOCOLS / "dynamic.yaml")
    rig = _rig(force_limit="30.0")
    with pytest.raises(ConfigError) as info:
        check_against_rig(loaded, rig, rig_file="lab.yaml")
    err = info.value
    assert err.field == "dynamic.perturbation.amplitude"
    assert err.line == _line(loaded.text, "amplitude: 40.0")
    assert "safety.force_limit" in err.problem and "lab.yaml" in err.problem
    assert str(err).startswith(f"{loaded.path}:{err.line}: dynamic.perturbation.amplitude: ")


def test_static_perturbation_faster_than_the_speed_limit():
    loaded = load_protocol(PROTOCOLS / "static.yaml")  # peaks at 0.1 m/s
    with pytest.raises(ConfigError) as info:
        check_against_rig(loaded, _rig(speed_limit="0.05"))
    assert info.value.field == "static.perturbation.amplitude"
    assert "safety.speed_limit" in info.value.problem


def test_reach_faster_than_the_admittance_speed_limit():
    loaded = load_protocol(PROTOCOLS / "dynamic.yaml")  # 0.23 + 0.14 m/s
    with pytest.raises(ConfigError) as info:
        check_against_rig(loaded, _rig(admittance_speed_limit="0.2"))
    assert info.value.field == "dynamic.movement_duration"
    with pytest.raises(ConfigError) as info:
        check_against_rig(loaded, _rig(admittance_speed_limit="0.3"))
    assert info.value.field == "dynamic.perturbation.amplitude"


def test_a_rig_object_names_its_file():
    from hapticlab.rig import Rig

    loaded = load_protocol(PROTOCOLS / "dynamic.yaml")
    with Rig.load(DEFAULT_RIG) as rig:
        check_against_rig(loaded, rig)
        with pytest.raises(ConfigError) as info:
            check_against_rig(loaded, rig, shoulder=(0.0, -0.55))
    assert str(DEFAULT_RIG) in info.value.problem
