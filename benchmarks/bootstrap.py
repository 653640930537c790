"""Benchmark: the bootstrap over trials of one paper-sized session.

Session: as ``benchmarks/analysis.py`` (experiment design of the paper from
the linear-arm simulation at 4 kHz: 100 static trials, 180 reaches of which 60
perturbed; simulated once into the temp folder, shared with that benchmark).
The session is analysed once with ``--method``; then

- ``--isolation fixed``: ``bootstrap_result`` (per-trial normal equations of
  both tasks, multinomial weights, 41 windows per replicate) on one core,
  timed over several repeats, with the analysis for comparison;
- ``--isolation rerun``: ``bootstrap_reisolated`` (the isolation re-run on
  every resample) on ``--workers`` processes (each single-threaded), timed
  over ``--repeats`` repeats.

Usage:  python benchmarks/bootstrap.py [--repeats 5] [--replicates 1000] [--session PATH]
        python benchmarks/bootstrap.py --isolation rerun --replicates 200 --workers 2
                                       [--method fji] [--repeats 3]
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one core, as the target says

import argparse  # noqa: E402
import resource  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from analysis import benchmark_session  # noqa: E402

from hapticlab.analysis.bootstrap import (  # noqa: E402
    bootstrap_result,
    bootstrap_trials,
    result_trial_terms,
)
from hapticlab.analysis.pipeline import AnalysisConfig, analyze_session  # noqa: E402
from hapticlab.analysis.reisolation import bootstrap_reisolated  # noqa: E402
from hapticlab.session import read_session  # noqa: E402


def _median(label: str, values: list[float]) -> float:
    m = statistics.median(values)
    print(
        f"{label:28} median {m:.3f} s  (min {min(values):.3f}, max {max(values):.3f}, "
        f"n={len(values)})"
    )
    return m


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--replicates", type=int, default=1000)
    parser.add_argument("--session", type=Path, help="existing session file to analyse")
    parser.add_argument("--method", default="fji")
    parser.add_argument("--isolation", choices=("fixed", "rerun"), default="fixed")
    parser.add_argument("--workers", type=int, default=1, help="processes (rerun)")
    args = parser.parse_args()
    session = read_session(benchmark_session(args.session), with_truth=False)
    config = AnalysisConfig(method=args.method)
    analyze_session(session, config)  # warm-up
    t_analysis = []
    for _ in range(args.repeats):
        t = time.perf_counter()
        result = analyze_session(session, config)
        t_analysis.append(time.perf_counter() - t)
    dy = result.dynamic_estimate
    print(
        f"session: {result.static.conditioned.n_perturbed} static, "
        f"{result.dynamic.conditioned.n_perturbed} perturbed dynamic trials, "
        f"{dy.n_windows} windows; {args.replicates} replicates"
    )
    if args.isolation == "rerun":
        rerun(result, args)
        return
    bootstrap_result(result, args.replicates)  # warm-up
    t_total, t_terms, t_reps = [], [], []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        boot = bootstrap_result(result, args.replicates)
        t1 = time.perf_counter()
        static, dynamic = result_trial_terms(result)
        t2 = time.perf_counter()
        bootstrap_trials(static, dynamic, result.config.window_trials, args.replicates)
        t3 = time.perf_counter()
        t_total.append(t1 - t0)
        t_terms.append(t2 - t1)
        t_reps.append(t3 - t2)
    m_analysis = _median(f"analysis ({args.method})", t_analysis)
    m_total = _median(f"bootstrap ({args.replicates})", t_total)
    _median("  per-trial terms", t_terms)
    _median("  replicates", t_reps)
    print(f"bootstrap / analysis: {m_total / m_analysis:.2f}")
    print(
        "K11 interval "
        f"[{boot.K_ci[0, 0, 0]:.2f}, {boot.K_ci[0, 0, 1]:.2f}] N m/rad "
        f"(estimate {result.K_q[0, 0]:.2f})"
    )


def _cpu_seconds() -> float:
    """User + system CPU time of this process and its finished children, s."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def rerun(result, args: argparse.Namespace) -> None:
    """Time the re-isolating bootstrap; print the median and the intervals' widths."""
    times, cpu = [], []
    for _ in range(args.repeats):
        c0 = _cpu_seconds()
        t = time.perf_counter()
        boot = bootstrap_reisolated(result, args.replicates, workers=args.workers)
        times.append(time.perf_counter() - t)
        cpu.append(_cpu_seconds() - c0)
    m = _median(f"rerun ({args.replicates}, {args.workers} workers)", times)
    c = _median("  CPU time, all processes", cpu)
    print(
        f"per replicate: {m / args.replicates * 1e3:.0f} ms wall, "
        f"{c / args.replicates * 1e3:.0f} ms CPU; failed {boot.n_failed}; "
        f"on {args.workers} idle cores: {c / args.workers:.0f} s"
    )
    fixed = bootstrap_result(result, 1000)
    ratio = (boot.K_ci[..., 1] - boot.K_ci[..., 0]) / (fixed.K_ci[..., 1] - fixed.K_ci[..., 0])
    print(
        "K11 interval "
        f"[{boot.K_ci[0, 0, 0]:.2f}, {boot.K_ci[0, 0, 1]:.2f}] N m/rad "
        f"(fixed [{fixed.K_ci[0, 0, 0]:.2f}, {fixed.K_ci[0, 0, 1]:.2f}]; estimate "
        f"{result.K_q[0, 0]:.2f}); K width rerun / fixed {ratio.ravel().round(2).tolist()}"
    )


if __name__ == "__main__":
    main()
