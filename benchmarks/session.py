"""Benchmark: the whole paper experiment on the simulated rig, unattended.

Runs ``protocols/experiment.yaml`` (100 static trials, 3 dynamic blocks of 60
reaches) on ``devices/simulated.yaml`` (4 kHz, simulated clock, linear arm)
with every prompt answered by its default, as ``hapticlab run ... --yes``
does, and prints the wall time, the experiment's simulated duration (the
session clock at the end), the speed-up over real time, the cost per control
cycle and the size of the session file; ``--repeats`` runs it again and
reports the median.

Usage:  python benchmarks/session.py [--repeats 1] [--protocol protocols/experiment.yaml]
"""

from __future__ import annotations

import argparse
import io
import statistics
import tempfile
import time
from pathlib import Path

import h5py

from hapticlab.protocols.operator import AutoOperator
from hapticlab.protocols.session import run_session

ROOT = Path(__file__).resolve().parents[1]


def one_run(protocol: Path, rig: Path) -> tuple[float, float, int, float, str]:
    with tempfile.TemporaryDirectory() as tmp:
        wall = time.perf_counter()
        result = run_session(
            protocol, rig, "BENCH", tmp, yes=True, operator=AutoOperator(io.StringIO())
        )
        wall = time.perf_counter() - wall
        with h5py.File(result.path) as f:
            t = f["raw/segment_00/samples/t"]
            simulated = float(t[-1] - t[0])
            cycles = int(t.shape[0])
        size_mb = result.path.stat().st_size / 1e6
        return wall, simulated, cycles, size_mb, result.summary.status


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--protocol", type=Path, default=ROOT / "protocols" / "experiment.yaml")
    p.add_argument("--rig", type=Path, default=ROOT / "devices" / "simulated.yaml")
    a = p.parse_args()
    runs = [one_run(a.protocol, a.rig) for _ in range(a.repeats)]
    for wall, sim, cycles, size, status in runs:
        print(
            f"{status}: wall {wall:7.1f} s, simulated {sim:7.1f} s ({sim / 60:.1f} min), "
            f"speed-up {sim / wall:5.2f}x, {1e6 * wall / cycles:5.1f} us/cycle, "
            f"{cycles} cycles, file {size:.0f} MB"
        )
    wall = statistics.median(r[0] for r in runs)
    sim = statistics.median(r[1] for r in runs)
    print(f"median: wall {wall:.1f} s for {sim / 60:.1f} min of experiment: {sim / wall:.2f}x")


if __name__ == "__main__":
    main()
