"""A real-time clock's late cycles: the simulated world on the cycle grid (D32) and the
bumpless admittance restart after a stall (D35), on a scripted clock."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from hapticlab.apparatus.exercise import ReachingExercise
from hapticlab.apparatus.manipulandum import RECORD_CHANNELS, Manipulandum, manipulandum_from_rig
from hapticlab.clock import GridClock
from hapticlab.control.loop import ControlLoop
from hapticlab.rig import DEFAULT_RIG, Rig
from hapticlab.session.recorder import MemorySink, SampleRecorder


class ScriptedRealTimeClock:
    """A real-time clock (``simulated = False``) whose every wake-up is 1 us late, and
    ``stalls[n]`` s late at the n-th sleep."""

    simulated = False

    def __init__(self, stalls: dict[int, float] | None = None) -> None:
        self.t = 0.000_123_4  # off every grid, as a wall clock is
        self.cycle_time = None
        self.stalls = stalls or {}
        self.sleeps = 0

    def now(self) -> float:
        return self.t

    def publish_cycle(self, t) -> None:
        self.cycle_time = t

    def sleep_until(self, t: float) -> None:
        self.sleeps += 1
        self.t = max(self.t + 1e-7, t + self.stalls.get(self.sleeps, 1e-6))

    def sleep(self, duration: float) -> None:
        self.sleep_until(self.t + duration)


def test_grid_clock_gives_the_running_cycle_on_the_physics_grid():
    clock = ScriptedRealTimeClock()
    grid = GridClock(clock, 1000.0, quantum_s=2.5e-4)
    clock.t = 1.000_37
    assert grid.now() == pytest.approx(1.00025)  # no loop: the wall time, rounded
    clock.publish_cycle(1.000_123)
    clock.t = 1.003  # however late the cycle is
    assert grid.now() == pytest.approx(1.0)
    clock.publish_cycle(None)
    assert grid.now() == pytest.approx(1.003)


def reach_with(stalls: dict[int, float], restart: bool = True, monkeypatch=None):
    spec = yaml.safe_load(DEFAULT_RIG.read_text())
    spec.update(clock="realtime", rate_hz=1000)
    spec["devices"]["force"]["options"]["rate_hz"] = 1000
    clock = ScriptedRealTimeClock(stalls)
    if not restart:
        monkeypatch.setattr(Manipulandum, "_restart_after_stall", lambda self, stall: None)
    with Rig.from_text(yaml.safe_dump(spec), "rig.yaml", clock=clock) as rig:
        rig.bring_up()
        sink = MemorySink()
        recorder = SampleRecorder(sink, RECORD_CHANNELS)
        m = manipulandum_from_rig(rig, recorder)
        m.enable()
        exercise = ReachingExercise.on_rig(m, rig, duration_s=2.5)
        timing = ControlLoop(clock, 1000.0).run(exercise)
        recorder.close(timing.as_attrs())
        data = sink.data()
    adm = data["mode"] == 3
    return exercise.log.trip, np.abs(data["wrench"][adm, :2]).max(), adm.sum()


def test_a_stall_in_admittance_is_restarted_bumplessly(monkeypatch):
    trip, peak, n = reach_with({})
    assert trip is None and n > 1000
    assert peak < 8.0  # the reach itself: 5.7 N
    # a 13 ms stall in the middle of the reach (cycle 1500, the handle at 0.2 m/s)
    trip, stalled_peak, _ = reach_with({1500: 0.0133})
    assert trip is None
    assert stalled_peak < 40.0  # measured 23 N
    # without the restart the admittance continues as if no time had passed, while the
    # drives extrapolated the reference for 13 ms: the stiff servo yanks the handle back
    trip, _, _ = reach_with({1500: 0.0133}, restart=False, monkeypatch=monkeypatch)
    assert trip is not None and trip.code in ("force", "speed")
