"""Rig files: validation with file:line:field errors, device building, rig lifecycle."""

from __future__ import annotations

import textwrap

import numpy as np
import pytest
from pydantic import BaseModel, ConfigDict, Field

from hapticlab.clock import SimulatedClock
from hapticlab.config import ConfigError, parse_yaml
from hapticlab.devices import ForceSensor, MotionCapture, ServoStage
from hapticlab.devices.lifecycle import DeviceFault, LifecycleState
from hapticlab.devices.readings import MocapFrame, StageFeedback, WrenchSample
from hapticlab.devices.registry import register_backend
from hapticlab.rig import DEFAULT_RIG, Rig, default_rig_path

# ---------------------------------------------------------------------------- fakes
CALLS: list[tuple[str, str]] = []
"""(device, call) of every backend call of every fake, in order."""


class _Options(BaseModel):
    model_config = ConfigDict(extra="forbid")
    fail_at: str | None = None
    """Backend call that raises (configure, activate, read, enable, ...)."""


class FakeBackend:
    Options = _Options

    def __init__(self, options, context) -> None:
        if getattr(options, "fail_at", None) == "construct":
            raise OSError("no such port /dev/ttyFAKE")
        self.options = options
        self.context = context
        self.device = context.device

    def _hook(self, name: str) -> None:
        CALLS.append((self.device, name))
        if self.options.fail_at == name:
            raise RuntimeError(f"fake {name} failure")

    def configure(self) -> dict[str, str]:
        self._hook("configure")
        return {"vendor": "fake"}

    def activate(self) -> None:
        self._hook("activate")

    def deactivate(self) -> None:
        self._hook("deactivate")

    def cleanup(self) -> None:
        self._hook("cleanup")

    def reset_fault(self) -> None:
        self._hook("reset_fault")


class FakeStage(FakeBackend):
    class Options(_Options):
        axis: int = Field(0, ge=0, le=1)
        resolution: float = Field(1e-6, gt=0)
        fault: str | None = None

    def enable(self) -> None:
        self._hook("enable")

    def disable(self) -> None:
        CALLS.append((self.device, "disable"))

    def write_setpoint(self, position_m: float, velocity_m_s: float) -> None:
        raise AssertionError("must never command motion")

    def home(self) -> None:
        raise AssertionError("must never home")

    def read(self) -> StageFeedback:
        self._hook("read")
        return StageFeedback(1.23e-4, 0.0, True, self.options.fault, self.context.clock.now())


class FakeForce(FakeBackend):
    full_scale = (500.0,) * 3 + (10.0,) * 3

    class Options(_Options):
        rate_hz: float = Field(1000.0, gt=0)
        frozen_counter: bool = False

    def read(self) -> WrenchSample:
        self._hook("read")
        t = self.context.clock.now()
        counter = 7 if self.options.frozen_counter else round(t * self.options.rate_hz)
        return WrenchSample(np.array([0.01, -0.02, 0.0, 0.0, 0.0, 0.0]), counter, False, t)


class FakeMocap(FakeBackend):
    marker_names = ("shoulder", "elbow", "wrist")

    class Options(_Options):
        rate_hz: float = Field(100.0, gt=0)

    def read(self) -> MocapFrame:
        self._hook("read")
        t = self.context.clock.now()
        markers = {m: np.zeros(3) for m in self.marker_names}
        return MocapFrame(int(t * self.options.rate_hz + 1e-9), t, markers, frozenset(), {})


class BadOptionsStage(FakeStage):
    def __init__(self, options, context) -> None:
        raise ValueError("axis 1 is already used by another stage")


def register_fakes() -> None:
    register_backend("stage", "fake", FakeStage)
    register_backend("force_sensor", "fake", FakeForce)
    register_backend("motion_capture", "fake", FakeMocap)
    register_backend("stage", "fake_rejecting", BadOptionsStage)


RIG = """\
rig: test-rig
clock: simulated
rate_hz: 1000

apparatus:
  stages: [x1, x2]
  force_sensor: force
  motion_capture: mocap

safety:
  speed_limit: 0.25
  force_limit: 100.0

devices:
  x1:
    kind: stage
    backend: fake
    travel: [-0.1, 0.1]
    options: {axis: 0}
  x2:
    kind: stage
    backend: fake
    options:
      axis: 1
      resolution: 1.0e-6
  force:
    kind: force_sensor
    backend: fake
    options: {rate_hz: 1000}
  mocap:
    kind: motion_capture
    backend: fake
"""
"""A valid rig of fake backends."""


def write_rig(tmp_path, text: str = RIG, name: str = "rig.yaml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def line_of(text: str, fragment: str, after: str | None = None) -> int:
    """1-based line of the first line containing ``fragment`` (below a line with ``after``)."""
    lines = text.splitlines()
    start = 0 if after is None else next(i for i, s in enumerate(lines) if after in s) + 1
    return next(i + 1 for i in range(start, len(lines)) if fragment in lines[i])


@pytest.fixture(autouse=True)
def fakes():
    register_fakes()
    CALLS.clear()
    yield
    CALLS.clear()


def load_error(tmp_path, text: str) -> ConfigError:
    path = write_rig(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        Rig.load(path)
    err = info.value
    assert str(err).startswith(f"{path}:{err.line}: ")
    return err


# ---------------------------------------------------------------------------- valid rig
def test_valid_rig_builds_devices_of_the_right_classes(tmp_path):
    path = write_rig(tmp_path)
    rig = Rig.load(path)
    assert rig.path == path and rig.text == RIG and rig.name == "test-rig"
    assert list(rig.devices) == ["x1", "x2", "force", "mocap"]
    assert [type(d) for d in rig.devices.values()] == [
        ServoStage,
        ServoStage,
        ForceSensor,
        MotionCapture,
    ]
    x1, x2 = rig.stages
    assert (x1.name, x2.name) == ("x1", "x2") and x1 is rig.device("x1")
    assert x1.travel == (-0.1, 0.1) and x2.travel == (-0.2, 0.2)  # the stage default
    assert isinstance(rig.force_sensor, ForceSensor) and rig.force_sensor.name == "force"
    assert isinstance(rig.motion_capture, MotionCapture)
    assert isinstance(rig.clock, SimulatedClock)
    assert x2.backend.options.resolution == 1e-6 and x2.backend.options.axis == 1
    assert x1.backend_name == "fake"
    # one context: same clock, sections and shared resources, each naming its device
    ctx = x1.backend.context
    assert ctx.device == "x1" and x2.backend.context.device == "x2"
    assert ctx.clock is rig.clock and ctx.rate_hz == 1000.0
    assert ctx.shared is rig.context.shared is x2.backend.context.shared
    assert set(ctx.sections) == {"apparatus", "safety"}
    assert ctx.sections["safety"].force_limit == 100.0
    assert ctx.sections["apparatus"].stages == ("x1", "x2")
    with pytest.raises(KeyError, match="known: x1, x2, force, mocap"):
        rig.device("nope")


def test_rig_lifecycle_up_and_down_in_order(tmp_path):
    rig = Rig.load(write_rig(tmp_path), clock=SimulatedClock(5.0))
    assert rig.clock.now() == 5.0
    rig.bring_up()
    assert all(d.state is LifecycleState.ACTIVE for d in rig.devices.values())
    assert [c for c in CALLS if c[1] == "activate"] == [
        (n, "activate") for n in ("x1", "x2", "force", "mocap")
    ]
    CALLS.clear()
    rig.bring_down()
    assert all(d.state is LifecycleState.UNCONFIGURED for d in rig.devices.values())
    assert [d for d, c in CALLS if c == "cleanup"] == ["mocap", "force", "x2", "x1"]
    with rig:
        rig.bring_up()
    assert all(d.state is LifecycleState.FINALIZED for d in rig.devices.values())
    rig.shutdown()  # always safe


def test_bring_up_failure_shuts_down_the_devices_already_up(tmp_path):
    text = RIG.replace("options: {rate_hz: 1000}", "options: {rate_hz: 1000, fail_at: activate}")
    rig = Rig.load(write_rig(tmp_path, text))
    with pytest.raises(DeviceFault, match="force: activate failed: fake activate failure"):
        rig.bring_up()
    states = {n: d.state for n, d in rig.devices.items()}
    assert states == {
        "x1": LifecycleState.FINALIZED,
        "x2": LifecycleState.FINALIZED,
        "force": LifecycleState.FINALIZED,
        "mocap": LifecycleState.UNCONFIGURED,  # never touched
    }
    # the stages were deactivated and cleaned up, last up first down
    down = [c for c in CALLS if c[1] in ("deactivate", "cleanup")]
    assert down == [
        ("force", "cleanup"),
        ("x2", "deactivate"),
        ("x2", "cleanup"),
        ("x1", "deactivate"),
        ("x1", "cleanup"),
    ]


def test_rig_from_text_and_shared_resources_closed(tmp_path):
    rig = Rig.from_text(RIG, "stored.yaml")
    assert rig.path is None and rig.source.file == "stored.yaml"

    class Bus:
        closed = False

        def close(self):
            Bus.closed = True

    rig.context.get_shared("bus", Bus)
    rig.shutdown()
    assert Bus.closed


def test_backend_constructor_errors_name_the_device(tmp_path):
    text = RIG.replace("options: {axis: 0}", "options: {axis: 0, fail_at: construct}")
    with pytest.raises(DeviceFault, match=r"^x1: backend 'fake' could not be created: .*ttyFAKE"):
        Rig.load(write_rig(tmp_path, text))
    text = RIG.replace("backend: fake\n    travel", "backend: fake_rejecting\n    travel")
    err = load_error(tmp_path, text)
    assert err.field == "devices.x1" and err.line == line_of(text, "x1:")
    assert "already used" in err.problem


# ---------------------------------------------------------------------------- errors
def test_unknown_top_level_key(tmp_path):
    text = RIG.replace("rate_hz: 1000\n", "rate_hz: 1000\nrate_hz_typo: 4000\n")
    err = load_error(tmp_path, text)
    assert err.line == line_of(text, "rate_hz_typo") == 4
    assert err.field == "rate_hz_typo" and "unknown field" in err.problem
    assert {"rig", "clock", "devices", "safety", "simulation"} <= set(err.allowed)
    assert "rig.yaml:4: rate_hz_typo: unknown field (allowed: rig, clock, " in str(err)


def test_wrong_type_in_safety(tmp_path):
    text = RIG.replace("force_limit: 100.0", "force_limit: lots")
    err = load_error(tmp_path, text)
    assert err.line == line_of(text, "force_limit") and err.field == "safety.force_limit"
    assert "must be a number" in err.problem and "'lots'" in err.problem
    assert f"rig.yaml:{err.line}: safety.force_limit: " in str(err)


def test_negative_limit_and_unknown_safety_field(tmp_path):
    text = RIG.replace("speed_limit: 0.25", "speed_limit: -1\n  hold: 3")
    err = load_error(tmp_path, text)
    assert err.field == "safety.speed_limit" and err.line == line_of(text, "speed_limit")
    assert "greater than 0" in err.problem
    # every error is reported, one line each
    second = err.more[0]
    assert second.field == "safety.hold" and second.line == line_of(text, "hold: 3")
    assert "hold_s" in second.allowed
    assert len(str(err).splitlines()) == 2


def test_clock_literal_lists_allowed_values(tmp_path):
    text = RIG.replace("clock: simulated", "clock: wallclock")
    err = load_error(tmp_path, text)
    assert err.line == 2 and err.field == "clock"
    assert "'wallclock'" in str(err) and "'simulated'" in str(err) and "'realtime'" in str(err)
    assert str(err).endswith("(allowed: 'simulated', 'realtime')")


def test_device_kind_lists_allowed_values(tmp_path):
    text = RIG.replace("kind: force_sensor", "kind: load_cell")
    err = load_error(tmp_path, text)
    assert err.field == "devices.force.kind" and err.line == line_of(text, "load_cell")
    assert set(err.allowed) == {"'stage'", "'force_sensor'", "'motion_capture'", "'display'"}


def test_missing_field_points_at_the_parent(tmp_path):
    text = RIG.replace("    kind: motion_capture\n", "")
    err = load_error(tmp_path, text)
    assert err.field == "devices.mocap.kind" and err.line == line_of(text, "mocap:", "devices:")
    assert "required" in err.problem
    err = load_error(tmp_path, RIG.replace("rig: test-rig\n", ""))
    assert err.field == "rig" and err.line == 1


def test_unknown_backend_lists_known_backends(tmp_path):
    text = RIG.replace(
        "backend: fake\n    options:\n      axis: 1", "backend: fakee\n    options:\n      axis: 1"
    )
    err = load_error(tmp_path, text)
    assert err.field == "devices.x2.backend"
    assert err.line == line_of(text, "backend: fakee")
    assert "unknown stage backend 'fakee'" in err.problem
    assert "fake" in err.allowed and "fake_rejecting" in err.allowed
    assert "(allowed: " in str(err) and "fake" in str(err).split("(allowed: ")[1]


def test_bad_backend_option_has_the_line_of_that_option(tmp_path):
    text = RIG.replace("resolution: 1.0e-6", "resolution: -1.0e-6")
    err = load_error(tmp_path, text)
    assert err.field == "devices.x2.options.resolution"
    assert err.line == line_of(text, "resolution:")
    assert "greater than 0" in err.problem
    # in a flow mapping, and an option the backend does not know
    text = RIG.replace("options: {rate_hz: 1000}", "options: {rate_hz: 1000, gain: 2}")
    err = load_error(tmp_path, text)
    assert err.field == "devices.force.options.gain" and err.line == line_of(text, "gain: 2")
    assert "unknown field" in err.problem and "rate_hz" in err.allowed


def test_apparatus_naming_a_missing_device(tmp_path):
    text = RIG.replace("force_sensor: force", "force_sensor: ati")
    err = load_error(tmp_path, text)
    assert err.field == "apparatus.force_sensor" and err.line == line_of(text, "force_sensor: ati")
    assert "no device 'ati'" in err.problem and err.allowed == ("force",)
    text = RIG.replace("stages: [x1, x2]", "stages:\n    - x1\n    - x3")
    err = load_error(tmp_path, text)
    assert err.field == "apparatus.stages.1" and err.line == line_of(text, "- x3")


def test_apparatus_naming_a_device_of_the_wrong_kind(tmp_path):
    text = RIG.replace("motion_capture: mocap", "motion_capture: force")
    err = load_error(tmp_path, text)
    assert err.field == "apparatus.motion_capture"
    assert err.line == line_of(text, "motion_capture: force")
    assert "is a force_sensor, not a motion_capture" in err.problem
    assert err.allowed == ("mocap",)


def test_default_apparatus_names_must_exist(tmp_path):
    text = RIG.replace("apparatus:\n  stages: [x1, x2]\n  force_sensor: force\n", "apparatus:\n")
    text = text.replace("apparatus:\n  motion_capture: mocap\n", "")
    err = load_error(tmp_path, text)
    assert err.field == "apparatus.stages.0" and "'stage_x1' (the default)" in err.problem
    assert err.line == line_of(text, "devices:")
    # no motion capture is allowed
    text = RIG.replace("motion_capture: mocap", "motion_capture: null")
    assert Rig.load(write_rig(tmp_path, text)).motion_capture is None


def test_travel_given_to_a_force_sensor(tmp_path):
    text = RIG.replace("options: {rate_hz: 1000}", "travel: [-0.1, 0.1]\n    options: {}")
    err = load_error(tmp_path, text)
    assert err.field == "devices.force.travel"
    assert err.line == line_of(text, "travel", "kind: force_sensor")
    assert "only stages have travel" in err.problem
    text = RIG.replace("travel: [-0.1, 0.1]", "travel: [0.1, -0.1]")
    err = load_error(tmp_path, text)
    assert err.field == "devices.x1.travel" and "min < max" in err.problem


def test_yaml_syntax_error(tmp_path):
    text = RIG.replace("options: {axis: 0}", "options: {axis: 0")
    err = load_error(tmp_path, text)
    assert err.field == "" and "YAML syntax error" in err.problem
    assert line_of(text, "options: {axis: 0") <= err.line <= line_of(text, "options: {axis: 0") + 2
    text = RIG.replace("  speed_limit: 0.25\n", "  speed_limit: 0.25\n   bad indent: 1\n")
    err = load_error(tmp_path, text)
    assert "YAML syntax error" in err.problem and err.line == line_of(text, "bad indent")


def test_duplicate_key(tmp_path):
    text = RIG.replace("  force_limit: 100.0\n", "  force_limit: 100.0\n  force_limit: 50\n")
    err = load_error(tmp_path, text)
    assert err.field == "safety.force_limit" and err.line == line_of(text, "force_limit: 50")
    assert f"first given at line {line_of(text, 'force_limit: 100')}" in err.problem


def test_empty_file_and_non_mapping(tmp_path):
    err = load_error(tmp_path, "# only a comment\n")
    assert "empty" in err.problem
    err = load_error(tmp_path, "- rig: a\n- devices: {}\n")
    assert "top level must be a mapping" in err.problem and "list" in err.problem
    with pytest.raises(ConfigError, match="cannot read the file"):
        Rig.load(tmp_path / "missing.yaml")


def test_yaml_source_merges_and_exponent_floats():
    text = "base: &b\n  a: 1\n  b: 2\nuse:\n  <<: *b\n  b: 3\nsmall: 1e-6\n"
    source = parse_yaml(text, "x.yaml")
    assert source.data["use"] == {"a": 1, "b": 3}
    assert source.data["small"] == 1e-6
    assert source.line(("use", "b")) == 6 and source.line(("use", "missing", 0)) == 4
    assert source.get(("use", "a")) == 1 and source.get(("nope",), "d") == "d"


def test_error_message_format():
    err = ConfigError("rig.yaml", 12, ("devices", "x1", "kind"), "invalid value 'x'", ["'stage'"])
    assert str(err) == "rig.yaml:12: devices.x1.kind: invalid value 'x' (allowed: 'stage')"
    assert ConfigError("f.yaml", None, (), "cannot read").args[0] == "f.yaml: cannot read"
    assert isinstance(err, ValueError)


# ---------------------------------------------------------------------------- the simulated rig
def test_default_rig_path_is_the_repository_file():
    assert default_rig_path() == DEFAULT_RIG and DEFAULT_RIG.name == "simulated.yaml"


def test_simulated_rig_loads():
    with Rig.load(default_rig_path()) as rig:
        assert list(rig.devices) == ["stage_x1", "stage_x2", "force", "mocap"]
        assert "simulation" in rig.context.sections
        rig.bring_up()
        rig.bring_down()
