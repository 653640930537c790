"""ControlLoop semantics, overrun policy and timing statistics; real-time scheduling.

No assertion depends on wall-clock timing values: the tests must pass on a noisy VM.
"""

import gc
import os
import sys
import threading

import h5py
import numpy as np
import pytest

from hapticlab.clock import RealTimeClock, SimulatedClock
from hapticlab.control import ControlLoop, LoopTiming, RealtimeStatus, realtime
from hapticlab.control.realtime import request_realtime, restore_scheduling


class FakeClock:
    """A clock whose time only the test moves: ``sleep_until`` jumps forward, ``stall`` too."""

    simulated = True

    def __init__(self, start: float = 0.0) -> None:
        self.t = float(start)

    def now(self) -> float:
        return self.t

    def sleep_until(self, t: float) -> None:
        self.t = max(self.t, t)

    def sleep(self, duration: float) -> None:
        self.t += max(0.0, duration)

    def stall(self, duration: float) -> None:
        self.t += duration


def _collector(stop_at=None):
    calls = []

    def step(k, t):
        calls.append((k, t))
        return stop_at is None or k < stop_at

    return calls, step


def test_simulated_loop_runs_exactly_n_cycles_on_the_grid():
    clock = SimulatedClock()
    loop = ControlLoop(clock, 4000.0)
    calls, step = _collector()
    timing = loop.run(step, max_cycles=10_000)
    assert timing.cycles == 10_000
    ks, ts = zip(*calls, strict=True)
    assert list(ks) == list(range(10_000))
    assert list(ts) == [k / 4000.0 for k in range(10_000)]
    assert clock.now() == 10_000 / 4000.0  # the run ends at the deadline after the last cycle
    assert timing.clock == "simulated"
    assert timing.achieved_rate_hz == pytest.approx(4000.0)
    for name in ("period_jitter", "lateness"):
        for stat in ("p50", "p99", "max"):
            assert getattr(timing, f"{name}_us_{stat}") == 0.0
    assert timing.compute_us_max >= timing.compute_us_p99 >= timing.compute_us_p50 >= 0.0
    assert timing.late_starts == timing.skipped_deadlines == 0
    starts, compute = loop.cycle_times()
    assert starts.shape == compute.shape == (10_000,)
    np.testing.assert_array_equal(starts, np.arange(10_000) / 4000.0)
    assert np.all(compute >= 0)


def test_grid_is_relative_to_the_start_time():
    clock = SimulatedClock(start=12.5)
    calls, step = _collector()
    ControlLoop(clock, 1000.0).run(step, max_cycles=5)
    assert [t for _, t in calls] == [12.5 + k / 1000.0 for k in range(5)]


def test_duration_bounds_the_deadlines():
    calls, step = _collector()
    timing = ControlLoop(SimulatedClock(), 1000.0).run(step, duration_s=0.2)
    assert timing.cycles == 200
    assert calls[-1][1] < 0.2
    assert timing.duration_s == pytest.approx(0.2)


def test_back_to_back_runs_continue_the_grid():
    clock = SimulatedClock()
    loop = ControlLoop(clock, 1000.0)
    first, step1 = _collector(stop_at=9)
    loop.run(step1)
    second, step2 = _collector()
    loop.run(step2, duration_s=0.005)
    assert [k for k, _ in second] == [0, 1, 2, 3, 4]  # k restarts
    times = [t for _, t in first + second]
    assert times == pytest.approx([k / 1000.0 for k in range(15)], abs=1e-15)
    assert np.all(np.diff(times) > 0)


def test_both_bounds_the_smaller_wins():
    _, step = _collector()
    loop = ControlLoop(SimulatedClock(), 100.0)
    assert loop.run(step, duration_s=1.0, max_cycles=7).cycles == 7
    assert loop.run(step, duration_s=0.05, max_cycles=70).cycles == 5
    assert loop.run(step, max_cycles=0).cycles == 0


def test_step_returning_false_stops_after_that_cycle():
    calls, step = _collector(stop_at=4)
    loop = ControlLoop(SimulatedClock(), 500.0)
    timing = loop.run(step)
    assert timing.cycles == 5
    assert [k for k, _ in calls] == [0, 1, 2, 3, 4]
    assert loop.timing is timing


def test_unbounded_run_grows_the_timing_arrays():
    calls, step = _collector(stop_at=999)
    loop = ControlLoop(SimulatedClock(), 1000.0, max_cycles_hint=3)
    timing = loop.run(step)
    assert timing.cycles == 1000
    starts, compute = loop.cycle_times()
    np.testing.assert_array_equal(starts, np.arange(1000) / 1000.0)
    assert compute.shape == (1000,)


def test_stop_from_inside_step():
    loop = ControlLoop(SimulatedClock(), 1000.0)
    seen = []

    def step(k, t):
        seen.append(k)
        if k == 6:
            loop.stop()
        return True

    timing = loop.run(step, max_cycles=100)
    assert timing.cycles == 7
    assert seen == list(range(7))
    # the flag is cleared by the next run
    assert loop.run(lambda k, t: True, max_cycles=3).cycles == 3


def test_stop_from_another_thread():
    loop = ControlLoop(RealTimeClock(), 1000.0)
    started = threading.Event()

    def step(k, t):
        started.set()
        return True

    stopper = threading.Thread(target=lambda: (started.wait(10), loop.stop()))
    stopper.start()
    timing = loop.run(step, duration_s=30.0)
    stopper.join()
    assert 1 <= timing.cycles < 30_000


def test_exception_propagates_with_timing():
    loop = ControlLoop(SimulatedClock(), 1000.0)

    def step(k, t):
        if k == 5:
            raise RuntimeError("device fault")
        return True

    with pytest.raises(RuntimeError, match="device fault") as info:
        loop.run(step, max_cycles=100)
    timing = info.value.loop_timing
    assert isinstance(timing, LoopTiming)
    assert timing.cycles == 5  # the cycle that raised is not counted
    assert loop.timing is timing
    assert loop.cycle_times()[0].shape == (5,)


def test_stall_skips_deadlines_and_keeps_the_grid_phase():
    rate = 4.0  # period 0.25 s: binary-exact times, and no real compute can overrun it
    period = 1.0 / rate
    clock = FakeClock()
    calls = []

    def step(k, t):
        calls.append((k, t))
        if k == 3:
            clock.stall(3.5 * period)  # cycle 4 starts at 6.5 periods, its deadline was 4
        return k < 7

    loop = ControlLoop(clock, rate)
    timing = loop.run(step)
    ks, ts = zip(*calls, strict=True)
    assert list(ks) == list(range(8))  # k still counts executed cycles
    # cycle 4 takes deadline 6, the latest passed: the grid keeps its phase
    expected = [0.0, 1.0, 2.0, 3.0, 6.0, 7.0, 8.0, 9.0]
    assert list(ts) == [x * period for x in expected]
    assert timing.late_starts == 1
    assert timing.skipped_deadlines == 2  # deadlines 4 and 5 never ran
    assert timing.overruns >= 1
    assert timing.lateness_us_max == pytest.approx(2.5 * period * 1e6)
    lateness = loop.cycle_lateness()
    assert lateness[4] == pytest.approx(2.5 * period)
    assert np.count_nonzero(lateness) == 1
    # the period between cycles 3 and 4 was 3.5 periods long: 2.5 too long
    assert timing.period_jitter_us_max == pytest.approx(2.5 * period * 1e6)


def test_late_by_less_than_a_period_keeps_the_grid():
    rate = 4.0
    period = 1.0 / rate
    clock = FakeClock()
    calls = []

    def step(k, t):
        calls.append(t)
        if k == 1:
            clock.stall(1.5 * period)  # cycle 2 starts half a period late
        return k < 4

    timing = ControlLoop(clock, rate).run(step)
    assert calls == [k * period for k in range(5)]
    assert timing.late_starts == timing.skipped_deadlines == 0
    assert timing.lateness_us_max == pytest.approx(0.5 * period * 1e6)


def test_realtime_loop_at_1khz():
    loop = ControlLoop(RealTimeClock(), 1000.0, realtime=True)
    policy_before = os.sched_getscheduler(0) if hasattr(os, "sched_getscheduler") else None
    timing = loop.run(lambda k, t: True, duration_s=0.2)
    if policy_before is not None:
        assert os.sched_getscheduler(0) == policy_before  # restored
    # A busy machine makes cycles late; the loop then skips deadlines but keeps the grid
    # (D35): every deadline of the 0.2 s is either run or counted as skipped.
    assert 1 <= timing.cycles <= 201
    assert 199 <= timing.cycles + timing.skipped_deadlines <= 201
    assert timing.clock == "realtime"
    assert timing.realtime_requested is True
    assert isinstance(timing.realtime_granted, bool)
    assert timing.realtime_message
    assert timing.achieved_rate_hz > 0
    assert 0.0 < timing.duration_s
    for name in ("period_jitter", "lateness", "compute"):
        p50, p99, vmax = (getattr(timing, f"{name}_us_{s}") for s in ("p50", "p99", "max"))
        assert 0.0 <= p50 <= p99 <= vmax
    assert 0 <= timing.overruns <= timing.cycles
    assert timing.overruns <= timing.late_starts + timing.compute_overruns
    assert timing.skipped_deadlines >= timing.late_starts
    starts, compute = loop.cycle_times()
    assert np.all(np.diff(starts) > 0)


def test_as_attrs_fits_hdf5(tmp_path):
    timing = ControlLoop(SimulatedClock(), 100.0, realtime=False).run(
        lambda k, t: True, max_cycles=10
    )
    attrs = timing.as_attrs(prefix="loop_")
    assert attrs["loop_cycles"] == 10
    assert all(isinstance(v, (float, int, str, bool)) for v in attrs.values())
    with h5py.File(tmp_path / "t.h5", "w") as f:
        f.attrs.update(attrs)
    with h5py.File(tmp_path / "t.h5", "r") as f:
        assert f.attrs["loop_clock"] == "simulated"
        assert f.attrs["loop_rate_hz"] == 100.0


def test_invalid_arguments():
    with pytest.raises(ValueError):
        ControlLoop(SimulatedClock(), 0.0)
    loop = ControlLoop(SimulatedClock(), 10.0)
    with pytest.raises(ValueError):
        loop.run(lambda k, t: True, duration_s=-1.0)


# -- real-time scheduling ---------------------------------------------------------------


def test_request_realtime_returns_a_status():
    status = request_realtime()
    try:
        assert isinstance(status, RealtimeStatus)
        assert isinstance(status.granted, bool)
        assert status.policy
        assert status.message
        if status.granted:
            assert status.policy == "SCHED_FIFO"
            assert os.sched_getscheduler(0) == os.SCHED_FIFO
    finally:
        restore_scheduling(status)
    if status.granted:
        assert os.sched_getscheduler(0) == status.previous_policy


def test_refused_request_says_how_to_grant(monkeypatch):
    if not hasattr(os, "sched_setscheduler"):
        pytest.skip("no POSIX scheduling on this platform")

    def refuse(*args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(realtime.os, "sched_setscheduler", refuse)
    status = request_realtime(80)
    assert status.granted is False
    assert "refused" in status.message
    assert "rtprio" in status.message and "CAP_SYS_NICE" in status.message
    restore_scheduling(status)  # a no-op, must not raise


def test_out_of_range_priority_is_not_granted():
    status = request_realtime(1000)
    assert status.granted is False
    restore_scheduling(status)


def test_refused_realtime_is_recorded_and_the_run_goes_on(monkeypatch):
    if not hasattr(os, "sched_setscheduler"):
        pytest.skip("no POSIX scheduling on this platform")

    def refuse(*args):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(realtime.os, "sched_setscheduler", refuse)
    timing = ControlLoop(SimulatedClock(), 1000.0, realtime=True).run(
        lambda k, t: True, max_cycles=20
    )
    assert timing.cycles == 20
    assert timing.realtime_requested and not timing.realtime_granted
    assert "rtprio" in timing.realtime_message


def test_interpreter_settings_are_restored():
    interval = sys.getswitchinterval()
    seen = {}

    def step(k, t):
        seen["gc"] = gc.isenabled()
        seen["interval"] = sys.getswitchinterval()
        if k == 3:
            raise KeyError("boom")
        return True

    loop = ControlLoop(RealTimeClock(), 1000.0, pause_gc=True)
    with pytest.raises(KeyError):
        loop.run(step, max_cycles=10)
    assert seen == {"gc": False, "interval": pytest.approx(1000.0**-1 / 20)}
    assert gc.isenabled()
    assert sys.getswitchinterval() == interval
