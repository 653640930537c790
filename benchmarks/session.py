"""Benchmark: the whole paper experiment on the simulated rig, unattended.

Runs ``protocols/experiment.yaml`` (100 static trials, 3 dynamic blocks of 60
reaches) on ``devices/simulated.yaml`` (4 kHz, simulated clock, linear arm)
with every prompt answered by its default, as ``hapticlab run ... --yes``
does, and prints the wall time, the experiment's simulated duration (the
session clock at the end), the speed-up over real time, the cost per control
cycle, per simulated second and per trial, and the size of the session file;
``--repeats`` runs it again and reports the medians.

``--quick`` runs the 8-trial protocol of ``tests/conftest.py`` instead (2
static trials, 2 blocks of 3 reaches, about 40 s of experiment): enough to
quote the cost per simulated second in a minute. The wall time is that of
``run_session`` (rig, devices, session file and the loop), without the
interpreter's start and imports.

Usage:  python benchmarks/session.py [--repeats 1] [--protocol protocols/experiment.yaml]
        python benchmarks/session.py --quick [--repeats 3]
"""

from __future__ import annotations

import argparse
import io
import statistics
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

import h5py

from hapticlab.protocols.operator import AutoOperator
from hapticlab.protocols.session import run_session

ROOT = Path(__file__).resolve().parents[1]

QUICK_PROTOCOL = ROOT / "protocols" / "small.yaml"
"""The 8-trial protocol (also the tests' small protocol)."""


class Run(NamedTuple):
    """One benchmark run: wall time (s), simulated time (s), control cycles, completed
    trials, file size (MB) and the session's status."""

    wall: float
    simulated: float
    cycles: int
    trials: int
    size_mb: float
    status: str


def one_run(protocol: Path, rig: Path, seed: int | None) -> Run:
    with tempfile.TemporaryDirectory() as tmp:
        wall = time.perf_counter()
        result = run_session(
            protocol, rig, "BENCH", tmp, yes=True, operator=AutoOperator(io.StringIO()), seed=seed
        )
        wall = time.perf_counter() - wall
        with h5py.File(result.path) as f:
            t = f["raw/segment_00/samples/t"]
            simulated = float(t[-1] - t[0])
            cycles = int(t.shape[0])
        size_mb = result.path.stat().st_size / 1e6
        summary = result.summary
        return Run(wall, simulated, cycles, summary.completed, size_mb, summary.status)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--protocol", type=Path, default=ROOT / "protocols" / "experiment.yaml")
    p.add_argument("--rig", type=Path, default=ROOT / "devices" / "simulated.yaml")
    p.add_argument("--quick", action="store_true", help="the 8-trial protocol instead")
    p.add_argument("--seed", type=int, default=1, help="seed of the trial list (as the e2e test)")
    a = p.parse_args()
    protocol = QUICK_PROTOCOL if a.quick else a.protocol
    runs = [one_run(protocol, a.rig, a.seed) for _ in range(a.repeats)]
    for r in runs:
        print(
            f"{r.status}: wall {r.wall:7.1f} s, simulated {r.simulated:7.1f} s "
            f"({r.simulated / 60:.1f} min), speed-up {r.simulated / r.wall:5.2f}x, "
            f"{1e6 * r.wall / r.cycles:5.1f} us/cycle, {r.wall / r.simulated:.3f} s per "
            f"simulated s, {r.wall / max(r.trials, 1):.2f} s per trial ({r.trials} trials), "
            f"{r.cycles} cycles, file {r.size_mb:.0f} MB"
        )
    wall = statistics.median(r.wall for r in runs)
    per_s = statistics.median(r.wall / r.simulated for r in runs)
    per_trial = statistics.median(r.wall / max(r.trials, 1) for r in runs)
    sim = statistics.median(r.simulated for r in runs)
    print(
        f"median of {len(runs)}: wall {wall:.1f} s for {sim / 60:.1f} min of experiment: "
        f"{sim / wall:.2f}x real time; {per_s:.3f} s wall per simulated s, "
        f"{per_trial:.2f} s per trial"
    )


if __name__ == "__main__":
    main()
