"""Benchmark: the whole paper experiment on the simulated rig, unattended.

Runs ``protocols/experiment.yaml`` (100 static trials, 3 dynamic blocks of 60
reaches) on ``devices/simulated.yaml`` (4 kHz, simulated clock, linear arm)
with every prompt answered by its default, as ``hapticlab run ... --yes``
does, and prints the wall time, the experiment's simulated duration (the
session clock at the end), the speed-up over real time, the cost per control
cycle, per simulated second and per trial, and the size of the session file;
``--repeats`` runs it again and reports the medians. On a shared machine the
CPU times (the process's, all threads, and the loop's thread alone) are the
figures that load changes least; on a quiet two-core machine the wall time
follows the loop's thread (the writer threads run on the other core).

``--quick`` runs the 8-trial protocol of ``tests/conftest.py`` instead (2
static trials, 2 blocks of 3 reaches, about 40 s of experiment): enough to
quote the cost per simulated second in a minute. The wall time is that of
``run_session`` (rig, devices, session file and the loop), without the
interpreter's start and imports.

``--live`` measures what the operator's live view costs the loop: the
protocol (``--quick`` for the small one) run alternately without and with the
view (drawn into a buffer as on a terminal, at its refresh rate), ``--repeats``
times each, and the compute time of the control cycles (the step's wall time,
p50 and p99 over every cycle of the run, from the file's loop timing) of both.

``--world`` measures the simulated world alone instead: physics steps per
wall second for each participant, the servo on (both stages hold the
handle, the arm holds its posture) and off (the arm reaches with the free
handle), and the cost of the first run, in a fresh process,
with numba's cache empty (it compiles the kernel and the manipulandum's control cycle)
and filled (it loads them).

``--cycles N`` runs ``N`` control cycles of the manipulandum on the simulated rig,
the stages holding and then ``N`` more in admittance mode (the arm holding its
posture; the recorder writing into a sink that drops the chunks), and prints
the loop thread's CPU time per cycle: a workload for an instruction count, which a
shared machine's load does not change, e.g. ``valgrind --tool=cachegrind
--cache-sim=no`` of ``--cycles 500`` and ``--cycles 2500``: the difference of the two
"I refs" over 4000 is the instructions of one cycle. Set ``NUMBA_CPU_NAME=generic
NUMBA_CPU_FEATURES=+sse2`` for the native warm-up run and both valgrind runs (so that
valgrind's runs load numba's cache instead of compiling for valgrind's CPU) and
``OPENBLAS_NUM_THREADS=1`` (an idle OpenBLAS thread's spinning counts otherwise).

Usage:  python benchmarks/session.py [--repeats 1] [--protocol protocols/experiment.yaml]
        python benchmarks/session.py --quick [--repeats 3]
        python benchmarks/session.py --world [--repeats 3]
        python benchmarks/session.py --live --quick [--repeats 2]
        valgrind --tool=cachegrind --cache-sim=no python benchmarks/session.py --cycles 500
"""

from __future__ import annotations

import argparse
import io
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

import h5py
import numpy as np

import hapticlab
from hapticlab.protocols.operator import AutoOperator
from hapticlab.protocols.session import run_session

ROOT = Path(__file__).resolve().parents[1]

QUICK_PROTOCOL = ROOT / "protocols" / "small.yaml"
"""The 8-trial protocol (also the tests' small protocol)."""


class Run(NamedTuple):
    """One benchmark run: wall time (s), CPU time of the process (s, all threads) and of
    the loop's thread (s), simulated time (s), control cycles, completed trials, file
    size (MB) and the session's status."""

    wall: float
    cpu: float
    loop_cpu: float
    simulated: float
    cycles: int
    trials: int
    size_mb: float
    status: str
    compute_us: tuple[float, float] = (0.0, 0.0)
    """p50 and p99 of the control cycles' compute time over the run, µs."""


def one_run(protocol: Path, rig: Path, seed: int | None, live: bool = False) -> Run:
    with tempfile.TemporaryDirectory() as tmp:
        wall, cpu, loop_cpu = time.perf_counter(), time.process_time(), time.thread_time()
        result = run_session(
            protocol,
            rig,
            "BENCH",
            tmp,
            yes=True,
            operator=AutoOperator(io.StringIO()),
            seed=seed,
            live=io.StringIO() if live else False,
        )
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        loop_cpu = time.thread_time() - loop_cpu
        with h5py.File(result.path) as f:
            t = f["raw/segment_00/samples/t"]
            simulated = float(t[-1] - t[0])
            cycles = int(t.shape[0])
            timing = f["raw/segment_00/loop_timing"]
            compute = np.concatenate([g["compute"][()] for g in timing.values()])
            p50, p99 = np.percentile(compute, [50, 99]) * 1e6
        size_mb = result.path.stat().st_size / 1e6
        summary = result.summary
        return Run(
            wall,
            cpu,
            loop_cpu,
            simulated,
            cycles,
            summary.completed,
            size_mb,
            summary.status,
            (float(p50), float(p99)),
        )


def live_main(protocol: Path, rig: Path, seed: int, repeats: int) -> None:
    """Compute time of the cycles without and with the live view, runs interleaved."""
    runs: dict[bool, list[Run]] = {False: [], True: []}
    for _ in range(repeats):
        for live in (False, True):
            r = one_run(protocol, rig, seed, live)
            runs[live].append(r)
            print(
                f"{'with' if live else 'without'} the view: compute p50 {r.compute_us[0]:.1f} µs, "
                f"p99 {r.compute_us[1]:.1f} µs, wall {r.wall:.1f} s ({r.cycles} cycles)",
                flush=True,
            )
    p99 = {k: statistics.median(r.compute_us[1] for r in v) for k, v in runs.items()}
    wall = {k: statistics.median(r.wall for r in v) for k, v in runs.items()}
    print(
        f"median of {repeats}: compute p99 {p99[False]:.1f} µs without, {p99[True]:.1f} µs "
        f"with the view ({100 * (p99[True] / p99[False] - 1):+.1f} %); wall "
        f"{wall[False]:.1f} s without, {wall[True]:.1f} s with"
    )


FIRST_RUN = """
import time
t = time.perf_counter()
from hapticlab.devices.simulated.world import SimulatedWorld
w = SimulatedWorld()
t1 = time.perf_counter()
w.enable_axis(0)
w.advance_to(0.01)
t2 = time.perf_counter()
from hapticlab.apparatus.manipulandum import manipulandum_from_rig
from hapticlab.rig import DEFAULT_RIG, Rig
rig = Rig.load(DEFAULT_RIG)
rig.bring_up()
t3 = time.perf_counter()
manipulandum_from_rig(rig)
print(t1 - t, t2 - t1, time.perf_counter() - t3)
"""
"""Import the world and build it, then run 10 ms with a servo on, then build the default
rig's manipulandum (its compiled control cycle): the first-run costs."""


def world_speed(participant: str, servo: bool, seconds: float = 2.0) -> float:
    """Physics steps per wall second of the world alone (4 kHz, noise on)."""
    from hapticlab.devices.simulated.world import SimulatedWorld, SimulationSection

    w = SimulatedWorld(SimulationSection(participant=participant))
    if servo:  # the stages hold the handle, the arm holds its posture (the static task)
        w.enable_axis(0)
        w.enable_axis(1)
        if w.participant is not None:
            w.participant.hold(w.present().position)
    elif w.participant is not None:  # the arm reaches with the free handle
        w.participant.reach((0.0, 0.0), seconds)
    w.advance_to(0.05)  # compiled or loaded
    k0, wall = w.step_index, time.perf_counter()
    w.advance_to(0.05 + seconds)
    return (w.step_index - k0) / (time.perf_counter() - wall)


def first_run_s(cache_dir: str) -> tuple[float, float, float]:
    """Wall times of :data:`FIRST_RUN` in a fresh interpreter with numba's cache in
    ``cache_dir``: import and build, the first 10 ms, the manipulandum (s)."""
    code = str(Path(hapticlab.__file__).resolve().parents[1])  # this process's code
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir, PYTHONPATH=code)
    out = subprocess.run(
        [sys.executable, "-c", FIRST_RUN], env=env, cwd=cache_dir, capture_output=True, text=True
    )
    if out.returncode:
        raise SystemExit(out.stderr.strip().splitlines()[-1])
    build, first, manipulandum = out.stdout.split()[-3:]
    return float(build), float(first), float(manipulandum)


def world_main(repeats: int) -> None:
    for participant in ("linear", "neuromechanical", "none"):
        for servo in (True, False):
            rates = [world_speed(participant, servo) for _ in range(repeats)]
            print(
                f"{participant:16s} servo {'on ' if servo else 'off'}: "
                f"{statistics.median(rates):9.0f} steps/s (median of {repeats})"
            )
    cold, warm = [], []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as cache:
            cold.append(first_run_s(cache))
            warm.append(first_run_s(cache))
    for name, runs in (("empty numba cache (compiles)", cold), ("filled cache", warm)):
        print(
            f"first run, {name}: import and build {statistics.median(r[0] for r in runs):.2f} s, "
            f"first 10 ms {statistics.median(r[1] for r in runs):.2f} s, the manipulandum "
            f"(its control cycle) {statistics.median(r[2] for r in runs):.2f} s "
            f"(median of {repeats})"
        )


class _DroppingSink:
    """A recorder sink that drops every chunk (the cycle's cost without the file's)."""

    def open(self, channels) -> None:
        pass

    def write_chunk(self, arrays, n: int) -> None:
        pass

    def close(self, attrs) -> None:
        pass


def cycles_main(rig_path: Path, n: int) -> None:
    """``n`` cycles holding, then ``n`` in admittance mode (see the module docstring)."""
    from hapticlab.apparatus.manipulandum import RECORD_CHANNELS, manipulandum_from_rig
    from hapticlab.control.loop import ControlLoop
    from hapticlab.rig import Rig
    from hapticlab.session.recorder import SampleRecorder

    rig = Rig.load(rig_path)
    for device in rig.devices.values():
        device.bring_up()
    recorder = SampleRecorder(_DroppingSink(), RECORD_CHANNELS)
    m = manipulandum_from_rig(rig, recorder)
    m.tare()
    m.enable()
    rig.world.participant.hold(rig.world.present().position)
    loop = ControlLoop(rig.clock, rig.spec.rate_hz)
    cpu = time.thread_time()
    loop.run(m.step, max_cycles=n)
    m.start_admittance()
    loop.run(m.step, max_cycles=n)
    cpu = time.thread_time() - cpu
    recorder.close()
    print(f"{2 * n} cycles: {1e6 * cpu / (2 * n):.2f} us of the loop thread's CPU time per cycle")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--protocol", type=Path, default=ROOT / "protocols" / "experiment.yaml")
    p.add_argument("--rig", type=Path, default=ROOT / "devices" / "simulated.yaml")
    p.add_argument("--quick", action="store_true", help="the 8-trial protocol instead")
    p.add_argument("--seed", type=int, default=1, help="seed of the trial list (as the e2e test)")
    p.add_argument("--world", action="store_true", help="the simulated world alone")
    p.add_argument("--live", action="store_true", help="loop timing without and with the view")
    p.add_argument("--cycles", type=int, help="N cycles holding, N in admittance; no output")
    a = p.parse_args()
    if a.cycles is not None:
        cycles_main(a.rig, a.cycles)
        return
    if a.world:
        world_main(a.repeats)
        return
    protocol = QUICK_PROTOCOL if a.quick else a.protocol
    if a.live:
        live_main(protocol, a.rig, a.seed, a.repeats)
        return
    runs = [one_run(protocol, a.rig, a.seed) for _ in range(a.repeats)]
    for r in runs:
        print(
            f"{r.status}: wall {r.wall:7.1f} s, simulated {r.simulated:7.1f} s "
            f"({r.simulated / 60:.1f} min), speed-up {r.simulated / r.wall:5.2f}x "
            f"(CPU {r.cpu:.1f} s: {r.simulated / r.cpu:5.2f}x; the loop's thread "
            f"{r.loop_cpu:.1f} s, {1e6 * r.loop_cpu / r.cycles:.1f} us/cycle), "
            f"{1e6 * r.wall / r.cycles:5.1f} us/cycle, {r.wall / r.simulated:.3f} s per "
            f"simulated s, {r.wall / max(r.trials, 1):.2f} s per trial ({r.trials} trials), "
            f"{r.cycles} cycles, file {r.size_mb:.0f} MB"
        )
    wall = statistics.median(r.wall for r in runs)
    per_s = statistics.median(r.wall / r.simulated for r in runs)
    per_trial = statistics.median(r.wall / max(r.trials, 1) for r in runs)
    sim = statistics.median(r.simulated for r in runs)
    cpu = statistics.median(r.cpu for r in runs)
    loop_cpu = statistics.median(r.loop_cpu for r in runs)
    print(
        f"median of {len(runs)}: wall {wall:.1f} s for {sim / 60:.1f} min of experiment: "
        f"{sim / wall:.2f}x real time (CPU {cpu:.1f} s: {sim / cpu:.2f}x; the loop's "
        f"thread {loop_cpu:.1f} s: {sim / loop_cpu:.2f}x); "
        f"{per_s:.3f} s wall per simulated s, "
        f"{per_trial:.2f} s per trial"
    )


if __name__ == "__main__":
    main()
