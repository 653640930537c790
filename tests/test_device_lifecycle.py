"""The lifecycle shared by all devices refuses commands outside ACTIVE, never silently."""

from __future__ import annotations

import numpy as np
import pytest

from hapticlab.clock import SimulatedClock
from hapticlab.devices import (
    DeviceFault,
    DeviceStateError,
    ForceSensor,
    LifecycleState,
    ServoStage,
    StageFeedback,
    StageLimitError,
    WrenchSample,
)
from hapticlab.devices.registry import (
    UnknownBackendError,
    backend_class,
    known_backends,
    register_backend,
)


class FakeStage:
    """A stage backend that records calls; ``fail`` makes the next call raise."""

    def __init__(self) -> None:
        self.calls: list[tuple] = []
        self.fail: str | None = None
        self.fault: str | None = None

    def _log(self, *call) -> None:
        self.calls.append(call)
        if self.fail == call[0]:
            raise OSError("bus error")

    def configure(self):
        self._log("configure")
        return {"vendor": "fake"}

    def activate(self):
        self._log("activate")

    def deactivate(self):
        self._log("deactivate")

    def cleanup(self):
        self._log("cleanup")

    def reset_fault(self):
        self._log("reset_fault")
        self.fault = None

    def enable(self):
        self._log("enable")

    def disable(self):
        self._log("disable")

    def write_setpoint(self, p, v):
        self._log("write_setpoint", p, v)

    def read(self):
        self._log("read")
        return StageFeedback(0.01, 0.0, True, self.fault, 0.0)

    def home(self):
        self._log("home")


class FakeSensor:
    full_scale = (100.0,) * 6

    def configure(self):
        return {}

    def activate(self):
        pass

    def deactivate(self):
        pass

    def cleanup(self):
        pass

    def reset_fault(self):
        pass

    def read(self):
        return WrenchSample(np.zeros(6), 1, False, 0.0)

    def tare(self):
        pass


def test_stage_refuses_motion_outside_active():
    backend = FakeStage()
    stage = ServoStage("stage_x1", backend)
    for action in (stage.enable, stage.home, lambda: stage.command_position(0.0)):
        with pytest.raises(DeviceStateError, match="unconfigured"):
            action()
    with pytest.raises(DeviceStateError, match="cannot read while unconfigured"):
        stage.read()
    stage.configure()
    assert stage.state is LifecycleState.INACTIVE and stage.identity == {"vendor": "fake"}
    stage.read()  # readings are allowed when inactive
    with pytest.raises(DeviceStateError, match="inactive"):
        stage.command_position(0.0)
    stage.activate()
    with pytest.raises(DeviceStateError, match="disabled"):
        stage.command_position(0.0)  # active but the power stage is off
    stage.enable()
    stage.command_position(0.05, 0.1)
    assert backend.calls[-1] == ("write_setpoint", 0.05, 0.1)
    with pytest.raises(StageLimitError, match="outside travel"):
        stage.command_position(0.25)
    stage.deactivate()
    assert ("disable",) in backend.calls and not stage.enabled
    with pytest.raises(DeviceStateError):
        stage.command_position(0.0)
    stage.cleanup()
    assert stage.state is LifecycleState.UNCONFIGURED


def test_wrong_transitions_are_refused():
    stage = ServoStage("s", FakeStage())
    with pytest.raises(DeviceStateError, match="cannot activate while unconfigured"):
        stage.activate()
    stage.configure()
    with pytest.raises(DeviceStateError, match="cannot configure while inactive"):
        stage.configure()
    with pytest.raises(DeviceStateError, match="cannot reset while inactive"):
        stage.reset()


def test_backend_exception_faults_the_device_and_reset_recovers():
    backend = FakeStage()
    stage = ServoStage("s", backend)
    stage.bring_up()
    stage.enable()
    backend.fail = "write_setpoint"
    with pytest.raises(DeviceFault, match="s: write a setpoint failed: bus error"):
        stage.command_position(0.0)
    assert stage.state is LifecycleState.FAULT
    with pytest.raises(DeviceStateError, match="fault"):
        stage.command_position(0.0)
    stage.disable()  # the safe stop is never refused
    backend.fail = None
    stage.reset()
    assert stage.state is LifecycleState.UNCONFIGURED and stage.fault_reason is None
    stage.bring_up()
    assert stage.state is LifecycleState.ACTIVE


def test_reported_drive_fault_faults_the_stage():
    backend = FakeStage()
    stage = ServoStage("s", backend)
    stage.bring_up()
    stage.enable()
    backend.fault = "following error"
    fb = stage.read()
    assert fb.fault == "following error"
    assert stage.state is LifecycleState.FAULT and not stage.enabled
    assert stage.fault_reason == "following error"


def test_sensor_tare_needs_active_and_shutdown_never_raises():
    sensor = ForceSensor("force", FakeSensor())
    sensor.configure()
    sensor.read()
    with pytest.raises(DeviceStateError, match="cannot tare while inactive"):
        sensor.tare()
    sensor.activate()
    sensor.tare()
    backend = FakeStage()
    stage = ServoStage("s", backend)
    stage.bring_up()
    backend.fail = "deactivate"
    stage.shutdown()  # swallows the backend error
    assert stage.state is LifecycleState.FINALIZED
    with pytest.raises(DeviceStateError, match="finalized"):
        stage.disable()


def test_unknown_backend_lists_the_known_ones():
    message = r"unknown stage backend 'nope'; known: .*simulated"
    with pytest.raises(UnknownBackendError, match=message):
        backend_class("stage", "nope")
    register_backend("motion_capture", "fake-lifecycle-test", FakeSensor)
    assert "fake-lifecycle-test" in known_backends("motion_capture")
    assert backend_class("motion_capture", "fake-lifecycle-test") is FakeSensor
    with pytest.raises(ValueError, match="unknown device kind"):
        known_backends("camera")


def test_simulated_clock_only_moves_forward():
    clock = SimulatedClock()
    clock.sleep_until(2.0)
    clock.sleep_until(1.0)
    assert clock.now() == 2.0
    clock.sleep(0.5)
    assert clock.now() == 2.5
