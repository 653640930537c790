"""The rig built from explicit objects: its world, its emulators, typed capabilities, registries."""

from __future__ import annotations

import textwrap

import pytest
from test_rig import RIG, FakeForce, FakeStage, line_of, load_error, register_fakes, write_rig

from hapticlab.devices.backends import GroupDelay, PeriodMean, RigCheck, SetpointDelay, WorldUser
from hapticlab.devices.registry import (
    BACKENDS,
    EMULATOR_KINDS,
    WORLDS,
    BackendContext,
    UnknownBackendError,
    backend_class,
    register_backend,
)
from hapticlab.registry import UnknownChoiceError
from hapticlab.rig import Rig

SIMULATED = """\
rig: sim
rate_hz: 1000
simulation:
  seed: 3
  participant: none
devices:
  stage_x1: {kind: stage, backend: simulated, options: {axis: 0}}
  stage_x2: {kind: stage, backend: simulated, options: {axis: 1}}
  force: {kind: force_sensor, backend: simulated}
  mocap: {kind: motion_capture, backend: simulated}
"""
"""A simulated rig (the apparatus section's default device names)."""


@pytest.fixture(autouse=True)
def fakes():
    register_fakes()


# ---------------------------------------------------------------------------- the world
def test_a_simulated_rig_hands_its_one_world_to_every_backend(tmp_path):
    with Rig.load(write_rig(tmp_path, SIMULATED)) as rig:
        assert rig.world is not None and rig.context.world is rig.world
        assert type(rig.world) is WORLDS.load("simulated")
        assert rig.world.simulation.seed == 3 and rig.world.participant is None
        for device in rig.devices.values():
            assert device.backend.world is rig.world
            assert device.backend.context.world is rig.world
        # no string key for the world is left in the shared resources
        assert not any(value is rig.world for value in rig.context.shared.values())


def test_a_rig_of_real_devices_has_no_world(tmp_path):
    with Rig.load(write_rig(tmp_path)) as rig:
        assert rig.world is None and rig.context.world is None and rig.emulators == {}


def test_simulated_backends_get_a_world_without_a_simulation_section(tmp_path):
    text = SIMULATED.replace("simulation:\n  seed: 3\n  participant: none\n", "")
    with Rig.load(write_rig(tmp_path, text)) as rig:
        assert rig.world is not None and "simulation" not in rig.context.sections
        assert rig.world.simulation == type(rig.world).Options()
        assert {id(d.backend.world) for d in rig.devices.values()} == {id(rig.world)}


def test_simulation_world_names_a_registered_world(tmp_path):
    text = SIMULATED.replace("  seed: 3\n", "  world: simulated\n  seed: 3\n")
    with Rig.load(write_rig(tmp_path, text)) as rig:
        assert rig.world.simulation.seed == 3

    text = SIMULATED.replace("  seed: 3\n", "  world: flatland\n  seed: 3\n")
    err = load_error(tmp_path, text)
    assert err.field == "simulation.world" and err.line == line_of(text, "world: flatland")
    assert "unknown simulated world 'flatland'" in err.problem
    assert list(err.allowed) == list(WORLDS.names()) and "simulated" in err.allowed


def test_a_run_time_world_is_built_by_the_rig(tmp_path):
    from pydantic import BaseModel, ConfigDict

    class FlatWorld:
        class Options(BaseModel):
            model_config = ConfigDict(extra="forbid")
            size: float = 1.0

        def __init__(self, context) -> None:
            self.context = context

        @classmethod
        def from_context(cls, context):
            return cls(context)

    WORLDS.add("flat-test", FlatWorld, replace=True)
    try:
        text = RIG.replace("devices:\n", "simulation:\n  world: flat-test\n  size: 2.5\ndevices:\n")
        with Rig.load(write_rig(tmp_path, text)) as rig:
            assert isinstance(rig.world, FlatWorld)
            assert rig.context.sections["simulation"].size == 2.5
            assert rig.device("x1").backend.context.world is rig.world
            # the world runs on the rig's grid clock, not on the session clock itself
            assert rig.world.context.clock is not rig.clock
        err = load_error(tmp_path, text.replace("size: 2.5", "sise: 2.5"))
        assert err.field == "simulation.sise"
    finally:
        WORLDS.remove("flat-test")


# ---------------------------------------------------------------------------- capabilities
class DelayedStage(FakeStage):
    setpoint_delay_s = 0.00025


class DelayedForce(FakeForce):
    group_delay_s = 0.002
    records_period_mean = True

    def period_mean(self):
        return [0.0] * 6


class CheckedStage(FakeStage):
    @classmethod
    def check_in_rig(cls, options, rate_hz, sections):
        if rate_hz > 500:
            raise ValueError(f"this drive cannot follow {rate_hz:g} Hz")


def test_capabilities_are_typed_protocols(tmp_path):
    assert isinstance(DelayedStage(FakeStage.Options(), BackendContext(None)), SetpointDelay)
    assert not isinstance(FakeStage(FakeStage.Options(), BackendContext(None)), SetpointDelay)
    assert isinstance(CheckedStage, RigCheck) and not isinstance(FakeStage, RigCheck)
    assert isinstance(BACKENDS["stage"].load("simulated"), WorldUser)
    assert isinstance(EMULATOR_KINDS.load("cia402_drive"), WorldUser)
    assert not isinstance(FakeStage, WorldUser)

    register_backend("stage", "delayed", DelayedStage)
    register_backend("force_sensor", "delayed", DelayedForce)
    text = RIG.replace("backend: fake\n    travel", "backend: delayed\n    travel").replace(
        "kind: force_sensor\n    backend: fake", "kind: force_sensor\n    backend: delayed"
    )
    with Rig.load(write_rig(tmp_path, text)) as rig:
        x1, x2 = rig.stages
        assert x1.setpoint_delay_s == 0.00025 and x2.setpoint_delay_s == 0.0
        assert isinstance(rig.force_sensor.backend, GroupDelay)
        assert isinstance(rig.force_sensor.backend, PeriodMean)
        assert rig.force_sensor.group_delay_s == 0.002 and rig.force_sensor.records_period_mean
    with Rig.load(write_rig(tmp_path)) as rig:
        assert rig.force_sensor.group_delay_s == 0.0 and not rig.force_sensor.records_period_mean


def test_a_rig_check_runs_when_the_file_is_loaded(tmp_path):
    register_backend("stage", "checked", CheckedStage)
    text = RIG.replace("backend: fake\n    travel", "backend: checked\n    travel")
    err = load_error(tmp_path, text)
    assert err.field == "devices.x1.options" and "cannot follow 1000 Hz" in err.problem
    with Rig.load(write_rig(tmp_path, text.replace("rate_hz: 1000", "rate_hz: 500"))) as rig:
        assert type(rig.device("x1").backend) is CheckedStage


# ---------------------------------------------------------------------------- registries
def test_backends_are_registries_with_the_old_functions():
    assert backend_class("stage", "canopen_cia402") is BACKENDS["stage"].load("canopen_cia402")
    assert BACKENDS["force_sensor"].group == "hapticlab.force_sensor_backends"
    assert {"simulated", "jr3_can", "netft_can"} <= set(BACKENDS["force_sensor"])
    with pytest.raises(UnknownBackendError, match="known: .*simulated") as info:
        backend_class("motion_capture", "kinect")
    assert isinstance(info.value, UnknownChoiceError)
    register_backend("stage", "again", FakeStage)
    register_backend("stage", "again", DelayedStage)  # replaces, as before
    assert backend_class("stage", "again") is DelayedStage


def test_an_unknown_emulator_kind_lists_the_registered_ones(tmp_path):
    text = textwrap.dedent(
        """\
        rig: emu
        emulators:
          drive: {kind: cia403_drive}
        devices:
          x1: {kind: stage, backend: fake}
          x2: {kind: stage, backend: fake, options: {axis: 1}}
          force: {kind: force_sensor, backend: fake}
          mocap: {kind: motion_capture, backend: fake}
        apparatus: {stages: [x1, x2], force_sensor: force, motion_capture: mocap}
        """
    )
    err = load_error(tmp_path, text)
    assert err.field == "emulators.drive.kind"
    assert "unknown emulator kind 'cia403_drive'" in err.problem
    assert sorted(err.allowed) == sorted(EMULATOR_KINDS.names())
    assert EMULATOR_KINDS.group == "hapticlab.emulators"
