"""Benchmark: full analysis of a paper-sized session on one core.

Session: experiment design of the paper (section 2.4.1) from the linear-arm
simulation at 4 kHz: 100 static trials, 180 reaches of which 60 perturbed.
Measures reading + analysis (``read_session`` + ``analyze_session`` with FJI),
the median of several runs, and peak Python-heap memory (tracemalloc, which
sees numpy's buffers) of one run.

Usage:  python benchmarks/analysis.py [--repeats 5] [--session PATH]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one core, as the target says

import argparse  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402
from pathlib import Path  # noqa: E402

from hapticlab.analysis.pipeline import AnalysisConfig, analyze_session  # noqa: E402
from hapticlab.session import read_session  # noqa: E402
from hapticlab.sim.session import SimulationConfig, simulate_session  # noqa: E402


def benchmark_session(path: Path | None) -> Path:
    """``path``, or the paper-sized experiment session simulated once into the temp folder."""
    if path is not None:
        return path
    path = Path(tempfile.gettempdir()) / "hapticlab-bench-experiment-seed0.h5"
    if not path.exists():
        t = time.perf_counter()
        simulate_session(path, SimulationConfig(seed=0, design="experiment"))
        print(f"simulated {path} in {time.perf_counter() - t:.1f} s")
    return path


def run(path: Path, method: str) -> dict[str, float]:
    t0 = time.perf_counter()
    session = read_session(path, with_truth=False)
    t1 = time.perf_counter()
    analyze_session(session, AnalysisConfig(method=method))
    t2 = time.perf_counter()
    return {"read": t1 - t0, "analysis": t2 - t1, "total": t2 - t0}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--session", type=Path, help="existing session file to analyse")
    parser.add_argument("--method", default="fji")
    args = parser.parse_args()
    path = benchmark_session(args.session)
    session = read_session(path, with_truth=False)
    n_static = len(session.static)
    n_dyn = len(session.dynamic)
    n_pert = sum(t.perturbed for t in session.dynamic)
    n_samples = sum(t.n_samples for t in session.static + session.dynamic)
    print(
        f"session: {n_static} static, {n_dyn} dynamic ({n_pert} perturbed) trials, "
        f"{n_samples / 1e6:.2f} M samples at {session.sample_rate_hz:.0f} Hz, "
        f"{path.stat().st_size / 2**20:.0f} MiB on disk"
    )
    del session
    run(path, args.method)  # warm-up: page cache, FFT plans, imports
    runs = [run(path, args.method) for _ in range(args.repeats)]
    for key in ("read", "analysis", "total"):
        values = [r[key] for r in runs]
        print(
            f"{key:9} median {statistics.median(values):.3f} s  "
            f"(min {min(values):.3f}, max {max(values):.3f}, n={len(values)})"
        )
    tracemalloc.start()
    run(path, args.method)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    print(f"peak memory (tracemalloc, read + analysis): {peak / 2**20:.0f} MiB")


if __name__ == "__main__":
    main()
