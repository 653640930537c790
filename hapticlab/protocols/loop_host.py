"""Starts the loop process of a rig with ``loop: {process: true}`` and serves it.

The main process calls :func:`start_loop_process` after bringing up its own
devices (the rig built as ``part="host"``); the new process (``spawn``: a
fresh interpreter, nothing inherited from the main process's threads) runs
:func:`serve`: it builds the rig file's emulators, world, stages and force
sensor itself (``part="loop"``), a :class:`~hapticlab.apparatus.manipulandum.Manipulandum`
on them, asks for ``SCHED_FIFO`` and ``mlockall`` and answers the main process
through a :class:`~hapticlab.apparatus.loop_process.LoopServer`. If it dies,
its devices die with it (in-process backends) or the drives quick-stop on the
silence of the SYNC (real or out-of-process drives). ``docs/control-loop.md``,
"The loop process".
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import signal
import time
from dataclasses import dataclass

import numpy as np

from hapticlab.apparatus.loop_process import (
    EVENT,
    SAMPLE,
    LoopProcessDied,
    LoopRings,
    LoopServer,
    ManipulandumProxy,
    RingRecorder,
    command_dtype,
)
from hapticlab.apparatus.manipulandum import Manipulandum
from hapticlab.clock import RealTimeClock
from hapticlab.config import parse_yaml
from hapticlab.control.realtime import request_realtime
from hapticlab.control.shm_ring import ShmRing
from hapticlab.devices import LifecycleState
from hapticlab.protocols.outputs import NullDisplay, SimulatedParticipantDisplay
from hapticlab.rig import Rig, parse_rig

SAMPLE_RING = 1 << 16
"""Samples the ring holds: 65 s at 1 kHz of a main process that takes none."""
COMMAND_RING = 16
PROFILE_S = 2.0
"""Longest path or force profile one command carries, s of cycles (the paper's: 0.4 s)."""
START_TIMEOUT_S = 120.0
"""Time for the loop process to import, build and bring up its devices."""

CUE_REACH, CUE_HOLD, CUE_FOLLOW = 1, 2, 3


@dataclass(frozen=True)
class LoopInfo:
    """What the loop process reports once its devices are up.

    Attributes
    ----------
    pid : int
    origin : float
        The loop process's clock origin (``perf_counter`` at its time 0): the
        session's, set on the main process's clock.
    realtime : str
        The :class:`~hapticlab.control.realtime.RealtimeStatus` message.
    force_delay_s : float
        The force sensor's group delay (stored in the session file).
    pi_truth : ndarray or None
        The simulated participant's true inertial parameters, if there is one.
    has_participant : bool
        The loop process's world has a simulated participant to cue.
    """

    pid: int
    origin: float
    realtime: str
    force_delay_s: float
    pi_truth: np.ndarray | None
    has_participant: bool


class LoopHost:
    """The running loop process: its proxy manipulandum and what it reported.

    Attributes
    ----------
    proxy : ManipulandumProxy
    info : LoopInfo
    """

    def __init__(self, proxy: ManipulandumProxy, info: LoopInfo) -> None:
        self.proxy = proxy
        self.info = info

    @property
    def pid(self) -> int:
        return self.info.pid

    def participant_display(self) -> NullDisplay | None:
        """A display that cues the loop process's simulated participant (None: there is none)."""
        return LoopParticipantDisplay(self.proxy) if self.info.has_participant else None

    def shutdown(self) -> None:
        """Disable the stages, shut the loop process's devices down and end it."""
        self.proxy.shutdown()


class LoopParticipantDisplay(NullDisplay):
    """The cues of :class:`~hapticlab.protocols.outputs.SimulatedParticipantDisplay`,
    sent to the participant in the loop process's world."""

    def __init__(self, proxy: ManipulandumProxy) -> None:
        self.proxy = proxy

    def go(self, target: np.ndarray, duration: float) -> None:
        t = np.asarray(target, dtype=float)
        self.proxy.cue(CUE_REACH, (float(t[0]), float(t[1]), float(duration)))

    def hold_still(self, posture: np.ndarray) -> None:
        p = np.asarray(posture, dtype=float)
        self.proxy.cue(CUE_HOLD, (float(p[0]), float(p[1])))

    def release(self) -> None:
        self.proxy.cue(CUE_FOLLOW, ())


def start_loop_process(rig: Rig) -> LoopHost:
    """Start the loop process of ``rig`` (built as ``part="host"``) and wait until it is ready.

    Call it before the rig's devices are brought up: the loop process chooses
    the session's time 0 (its clock's origin, once its devices and world are
    built) and ``rig.clock`` takes it, so both processes read the same time
    and the simulated world starts at time 0 as in one process. A script that
    calls it needs the ``if __name__ == "__main__":`` guard (``spawn``).

    Raises
    ------
    LoopProcessDied
        The loop process could not build or bring up its devices (the message says why).
    """
    spec = rig.spec
    if not isinstance(rig.clock, RealTimeClock):
        raise ValueError("a loop process needs the real-time clock")
    rate = float(spec.rate_hz)
    max_rows = max(1024, int(math.ceil(PROFILE_S * rate)))
    rings = (
        ShmRing.create(SAMPLE, SAMPLE_RING),
        ShmRing.create(command_dtype(max_rows), COMMAND_RING),
        ShmRing.create(EVENT, 64),
    )
    names = LoopRings(rings[0].name, rings[1].name, rings[2].name, max_rows)
    ctx = mp.get_context("spawn")
    conn, child_conn = ctx.Pipe()
    process = ctx.Process(
        target=serve,
        args=(rig.text, str(rig.path or "<rig>"), names, child_conn),
        name="hapticlab-loop",
        daemon=True,
    )
    process.start()
    child_conn.close()
    proxy = ManipulandumProxy(
        process, conn, rings, spec.apparatus, spec.safety, rate, rig.clock, None
    )
    try:
        status, detail, _ = proxy.receive(START_TIMEOUT_S)
    except LoopProcessDied:
        proxy.shutdown()
        raise
    if status != "ready":
        proxy.shutdown()
        raise LoopProcessDied(f"the loop process could not start: {detail}")
    rig.clock.origin = detail.origin
    return LoopHost(proxy, detail)


def serve(rig_text: str, rig_file: str, rings: LoopRings, conn) -> None:
    """The loop process's main function (``spawn`` target)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the main process's to handle
    try:
        # import the backends, emulators and world the file names before time 0: on a
        # real-time clock a simulated world runs from time 0, the stages still disabled
        parse_rig(parse_yaml(rig_text, rig_file))
    except Exception:  # noqa: BLE001, S110 - Rig.from_text below reports it
        pass
    clock = RealTimeClock()
    rig = None
    m = None
    server = None
    try:
        rig = Rig.from_text(rig_text, rig_file, clock, part="loop")
        # time 0 is now, the devices built: a simulated world on this clock starts its
        # physics here (building it, compiled kernels loaded, takes seconds on a busy
        # machine, during which a disabled handle would drift)
        clock.origin = time.perf_counter()
        spec = rig.spec
        rig.bring_up()
        recorder = RingRecorder()
        m = Manipulandum(
            rig.stages,
            rig.force_sensor,
            spec.apparatus,
            spec.safety,
            clock,
            spec.rate_hz,
            recorder,
        )
        # the world's participant, or the emulator process's link to it
        participant = rig.simulated_participant
        cues = None if participant is None else SimulatedParticipantDisplay(participant)
        pi_truth = None if participant is None else np.asarray(participant.truth()["pi"])

        def cue(kind: int, a: np.ndarray) -> None:
            if cues is None:
                return
            if kind == CUE_REACH:
                cues.go(a[:2], float(a[2]))
            elif kind == CUE_HOLD:
                cues.hold_still(a[:2])
            elif kind == CUE_FOLLOW:
                cues.release()

        def reset_faulted_devices() -> None:
            for device in rig.devices.values():
                if device.state is LifecycleState.FAULT:
                    device.reset()
                    device.bring_up()

        loop = spec.loop
        if loop.cpu is not None:
            os.sched_setaffinity(0, {loop.cpu})
        status = request_realtime(loop.priority, lock_memory=loop.lock_memory)
        server = LoopServer(
            m,
            recorder,
            rings,
            conn,
            priority=loop.priority,
            cue=cue,
            calls={"cue": cue, "reset_faulted_devices": reset_faulted_devices},
        )
        info = LoopInfo(
            os.getpid(),
            clock.origin,
            status.message,
            float(rig.force_sensor.group_delay_s),
            pi_truth,
            cues is not None,
        )
        conn.send(("ready", info, None))
        server.serve()
    except BaseException as exc:  # noqa: BLE001 - reported to the main process
        try:
            conn.send(("failed", f"{type(exc).__name__}: {exc}", None))
        except OSError:
            pass
    finally:
        if m is not None:
            try:
                m.disable()
            except Exception:  # noqa: BLE001, S110 - shutdown must go on
                pass
        if server is not None:
            server.close()
        if rig is not None:
            rig.shutdown()
