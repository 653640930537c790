"""The control cycle in its own process (hapticlab.apparatus.loop_process,
hapticlab.protocols.loop_host): the proxy's samples, commands and their latency, and a
crash of the loop process (SIGKILL mid-run) noticed, recorded and reported.

These tests run the loop process on the real-time clock (devices/simulated-rt.yaml);
they assert counts, order and statuses, not timing, except the time from the kill to
the main process's notice, which gets a generous bound (NOTICE_WITHIN_S, see there).
"""

from __future__ import annotations

import io
import os
import signal
import threading
import time
from pathlib import Path

import h5py
import hdf5plugin  # noqa: F401 - the session files' compression filter
import numpy as np
import pytest
from tiny_protocol import tiny_protocol

from hapticlab.apparatus.loop_process import ROW_WIDTH, LoopProcessDied
from hapticlab.apparatus.manipulandum import RECORD_CHANNELS, Mode
from hapticlab.config import ConfigError
from hapticlab.protocols.loop_host import start_loop_process
from hapticlab.protocols.operator import AutoOperator
from hapticlab.protocols.runner import LOOP_DIED
from hapticlab.protocols.session import run_session
from hapticlab.rig import Rig

ROOT = Path(__file__).resolve().parents[1]
RIG = ROOT / "devices" / "simulated-rt.yaml"
NOTICE_WITHIN_S = 1.0
"""Kill to notice, wall time. The main process checks the loop process's sentinel at
every empty poll of the sample ring (a quarter period) and declares a silent loop dead
after 0.25 s; 1 s leaves room for a main process descheduled on a busy machine."""


class Rows:
    """A recorder that keeps every packed row (the HDF5 writer's place)."""

    channels = RECORD_CHANNELS

    def __init__(self) -> None:
        self.rows: list[np.ndarray] = []

    def write_packed(self, row: np.ndarray) -> None:
        self.rows.append(np.array(row))


def rig_text_without_participant() -> str:
    """devices/simulated-rt.yaml without the simulated participant: on the real-time clock
    the simulated world runs while the stages are still disabled, and its participant lets
    the free handle drift (tens of mm a second); without one the handle stays put, however
    long a busy machine takes to get to enable()."""
    return RIG.read_text().replace("participant: linear", "participant: none")


@pytest.fixture
def loop():
    rig = Rig.from_text(rig_text_without_participant(), str(RIG), part="host")
    host = start_loop_process(rig)
    try:
        rig.bring_up()
        yield rig, host
    finally:
        host.shutdown()
        rig.shutdown()
        assert not host.proxy.process.is_alive()


def test_the_host_rig_builds_no_loop_device_and_a_simulated_clock_refuses_a_loop_process(
    tmp_path,
):
    rig = Rig.load(RIG, part="auto")
    try:
        assert rig.part == "host"
        assert not set(rig.devices) & {"stage_x1", "stage_x2", "force"}
        assert rig.world is None  # the loop process builds it
    finally:
        rig.shutdown()
    text = RIG.read_text().replace("clock: realtime", "clock: simulated")
    with pytest.raises(ConfigError, match="loop process needs clock: realtime"):
        Rig.from_text(text, "sim.yaml")


def test_samples_arrive_in_order_and_commands_take_effect_in_the_loop(loop):
    rig, host = loop
    m = host.proxy
    rows = Rows()
    m.recorder = rows
    m.enable()
    assert m.mode is Mode.HOLD
    seen: list[tuple[int, int, float]] = []
    target = m.x + np.array([0.0, 0.01])

    def step(k: int, cycle: int, t: float) -> bool:
        seen.append((k, cycle, t))
        if k == 5:
            m.capture_begin(2000)
            m.move_to(target, 0.2)
            # until the loop applies it, the proxy says what the manipulandum would
            assert m.mode is Mode.POSITION
        return k < 400 and not (k > 5 and m.mode is Mode.HOLD)

    timing, starts, compute = m.run(step)
    assert timing.clock == "realtime" and timing.realtime_granted
    ks = np.array([s[0] for s in seen])
    cycles = np.array([s[1] for s in seen])
    np.testing.assert_array_equal(ks, np.arange(ks.size))  # none lost, none reordered
    # the session's cycles, consecutive (the cycles that held between the runs, after
    # enable(), came before: they are not recorded)
    first = int(cycles[0])
    np.testing.assert_array_equal(cycles, first + np.arange(cycles.size))
    # every sample the loop produced is recorded, also those after the last step
    assert len(rows.rows) == timing.cycles == starts.size == compute.size
    assert len(rows.rows) >= len(seen) and m.next_cycle == first + timing.cycles
    table = np.array(rows.rows)
    assert table.shape[1] == ROW_WIDTH
    t = table[:, 0]
    np.testing.assert_allclose(np.diff(t)[np.diff(t) < 1.5e-3], 1e-3, atol=1e-9)  # the grid
    applied = m.applied(m.last_path_seq)
    assert applied is not None
    cycle, t_applied, index = applied
    assert cycle > first + 5 and t_applied == pytest.approx(t[cycle - first])
    cap = m.capture_end()
    assert cap["t"][index] == t_applied  # the capture index of the path's first sample
    assert m.mode is Mode.HOLD  # the move ended: held at the target
    np.testing.assert_allclose(m.x, target, atol=2e-4)
    m.disable()
    assert m.mode is Mode.DISABLED


def test_the_cycle_holds_between_runs_while_the_stages_are_enabled(loop):
    _, host = loop
    m = host.proxy
    m.enable()
    c0 = m.next_cycle
    time.sleep(0.3)
    m.hold()  # a call between runs: its state has the loop's cycle
    c1 = m.next_cycle
    # 300 cycles at 1 kHz; at least 50 also on a busy machine (counts, not timing)
    assert c1 - c0 >= 50
    m.disable()
    c2 = m.next_cycle
    time.sleep(0.1)
    m.clear_trip()
    assert m.next_cycle == c2  # disabled: nothing steps
    assert m.mode is Mode.DISABLED


class RecordingOperator(AutoOperator):
    """--yes answers; every message with its wall time."""

    def __init__(self) -> None:
        super().__init__(io.StringIO())
        self.messages: list[tuple[float, str]] = []

    def info(self, message: str) -> None:
        self.messages.append((time.monotonic(), message))
        super().info(message)


@pytest.mark.slow
def test_a_killed_loop_process_is_noticed_recorded_and_the_session_ends(tmp_path):
    protocol = tmp_path / "tiny.yaml"
    protocol.write_text(tiny_protocol(settle_s=2.0))
    # static trials only, no participant: the handle stays where it is while the stages
    # are still disabled, however long a busy machine takes to start the session
    rig = tmp_path / "rig.yaml"
    rig.write_text(rig_text_without_participant())
    operator = RecordingOperator()
    killed: dict[str, float] = {}

    def kill_when_trials_run() -> None:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            started = [m for _, m in operator.messages if m.startswith("Loop process ")]
            if started and any("Start static task" in m for _, m in operator.messages):
                pid = int(started[0].split()[2].rstrip(":"))
                time.sleep(1.5)  # mid-run: the first trial settles for 2 s
                killed["t"] = time.monotonic()
                killed["pid"] = pid
                os.kill(pid, signal.SIGKILL)
                return
            time.sleep(0.05)

    killer = threading.Thread(target=kill_when_trials_run, daemon=True)
    killer.start()
    out = tmp_path / "killed.h5"
    result = run_session(protocol, rig, "KILL", yes=True, operator=operator, file=out)
    killer.join(5)
    assert "t" in killed, "the loop process was never killed"
    summary = result.summary
    assert summary.status == LOOP_DIED, summary.trips
    assert "SIGKILL" in summary.detail
    told = [(t, m) for t, m in operator.messages if m.startswith("LOOP PROCESS DIED")]
    assert told, "the operator was not told"
    assert told[0][0] - killed["t"] < NOTICE_WITHIN_S
    with h5py.File(out, "r") as f:
        assert f.attrs["run_status"] == LOOP_DIED
        events = f["events/segment_00"]
        triggers = [x.decode() for x in events["trigger"][:]]
        assert "loop_process_died" in triggers
        assert f["raw/segment_00/samples/t"].shape[0] > 1000  # the samples before the kill
    with pytest.raises(ProcessLookupError):  # its devices went with it
        os.kill(killed["pid"], 0)
    assert LoopProcessDied.__mro__[1] is RuntimeError
