"""Coverage of the bootstrap intervals on the independent test bed (issue 16 item 4).

For every case of ``hapticlab.sim.testbed.CASES`` (sessions cached by
``benchmarks/robustness.py``'s ``case_file``) and every method asked for, the
session is analysed once; then the 95 % intervals of D and K are computed both
ways, with the isolation held fixed (``--bootstrap-isolation fixed``,
:func:`hapticlab.analysis.bootstrap.bootstrap_result`) and re-run in every
replicate (``rerun``, :func:`hapticlab.analysis.reisolation.bootstrap_reisolated`),
and each is checked against the truth in the file: coverage = elements of D
(four) and K (three distinct) whose interval holds the true value. Printed:
case x method rows (NAE % of D and K, coverage fixed -> rerun, the rerun
interval's mean half-width relative to the truth) and a summary per method.

Usage:  python benchmarks/interval_coverage.py [--cases A B ...] [--methods fji gom ...]
                                      [--fixed 1000] [--rerun 200] [--rerun-for mfji=50]
                                      [--workers 2] [--dir CACHE] [--json OUT.json]
        python benchmarks/interval_coverage.py --table OUT.json   (the table of a saved run)
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from robustness import case_file

from hapticlab.analysis.bootstrap import bootstrap_result, percentile_interval
from hapticlab.analysis.pipeline import AnalysisConfig, analyze_session
from hapticlab.analysis.reisolation import bootstrap_reisolated
from hapticlab.analysis.summary import result_summary
from hapticlab.session import read_session
from hapticlab.sim import testbed

D_ELEMENTS = ((0, 0), (0, 1), (1, 0), (1, 1))
K_ELEMENTS = ((0, 0), (0, 1), (1, 1))


def covered(ci: np.ndarray, truth: np.ndarray, elements) -> list[bool]:
    """Whether each element's interval ``ci[i, j] = [lower, upper]`` holds ``truth[i, j]``."""
    return [bool(ci[i, j, 0] <= truth[i, j] <= ci[i, j, 1]) for i, j in elements]


def half_width(ci: np.ndarray, truth: np.ndarray, elements) -> float:
    """Mean half-width of the intervals relative to the true values' scale, %."""
    scale = np.abs(truth).max()
    return float(np.mean([(ci[i, j, 1] - ci[i, j, 0]) / 2.0 / scale for i, j in elements]) * 100)


def run_case(path: Path, method: str, n_fixed: int, n_rerun: int, workers: int) -> dict:
    """One session and method: estimate, NAE, both intervals and their coverage."""
    session = read_session(path, with_truth=True)
    t0 = time.perf_counter()
    result = analyze_session(session, AnalysisConfig(method=method))
    t1 = time.perf_counter()
    s = result_summary(result)
    D_t, K_t = np.array(s["truth"]["D_q"]), np.array(s["truth"]["K_q"])
    row: dict = {
        "method": method,
        "D": float(np.mean(s["nae"]["D_q"])),
        "K": float(np.mean([s["nae"]["K_q"][0][0], s["nae"]["K_q"][0][1], s["nae"]["K_q"][1][1]])),
        "analysis_s": t1 - t0,
    }
    fixed = bootstrap_result(result, n_fixed)
    t2 = time.perf_counter()
    rerun = bootstrap_reisolated(result, n_rerun, workers=workers)
    t3 = time.perf_counter()
    replicates = (  # the rerun intervals without the isolation's bias term (if any)
        percentile_interval(rerun.D_boot, rerun.level),
        percentile_interval(rerun.K_boot, rerun.level),
    )
    for name, (D_ci, K_ci) in (
        ("fixed", (fixed.D_ci, fixed.K_ci)),
        ("replicates", replicates),
        ("rerun", (rerun.D_ci, rerun.K_ci)),
    ):
        row[f"{name}_D"] = covered(D_ci, D_t, D_ELEMENTS)
        row[f"{name}_K"] = covered(K_ci, K_t, K_ELEMENTS)
        row[f"{name}_width_D"] = half_width(D_ci, D_t, D_ELEMENTS)
        row[f"{name}_width_K"] = half_width(K_ci, K_t, K_ELEMENTS)
        row[f"{name}_ci_D"] = np.asarray(D_ci).tolist()
        row[f"{name}_ci_K"] = np.asarray(K_ci).tolist()
    row["truth_D"], row["truth_K"] = D_t.tolist(), K_t.tolist()
    row.update(
        fixed_s=t2 - t1,
        rerun_s=t3 - t2,
        n_rerun=rerun.n_boot,
        n_failed=rerun.n_failed,
        replicate_warnings=rerun.replicate_warnings,
    )
    return row


def _cov(flags: list[bool]) -> str:
    return f"{sum(flags)}/{len(flags)}"


def table(results: dict[str, list[dict]]) -> str:
    """Case x method rows and the summary per method, as text."""
    lines = [
        f"{'case':<14}{'method':<7}{'D %':>6}{'K %':>6}   cov D fixed->repl->rerun"
        "   cov K fixed->repl->rerun   half-width D, K % (rerun)"
    ]
    for case, rows in results.items():
        for r in rows:
            repl_D = r.get("replicates_D", r["rerun_D"])
            repl_K = r.get("replicates_K", r["rerun_K"])
            lines.append(
                f"{case:<14}{r['method']:<7}{r['D']:>6.1f}{r['K']:>6.1f}   "
                f"{_cov(r['fixed_D']):>5} -> {_cov(repl_D)} -> {_cov(r['rerun_D']):<5}     "
                f"{_cov(r['fixed_K']):>5} -> {_cov(repl_K)} -> {_cov(r['rerun_K']):<5}     "
                f"{r['rerun_width_D']:5.1f}, {r['rerun_width_K']:5.1f}"
            )
    lines += [
        "",
        "per method over the cases: coverage of D, K elements (fixed -> rerun); repl: the rerun"
        " replicates' percentile interval without the isolation's bias term (the same where a"
        " method gives none)",
    ]
    methods = list(dict.fromkeys(r["method"] for rows in results.values() for r in rows))
    for m in methods:
        rows = [r for rs in results.values() for r in rs if r["method"] == m]

        def pooled(key: str, rows=rows) -> str:
            flags = [f for r in rows for f in r[key]]
            return f"{sum(flags)}/{len(flags)} ({100 * np.mean(flags):.0f} %)"

        both_f = [f for r in rows for f in r["fixed_D"] + r["fixed_K"]]
        both_r = [f for r in rows for f in r["rerun_D"] + r["rerun_K"]]
        both_p = [
            f
            for r in rows
            for f in r.get("replicates_D", r["rerun_D"]) + r.get("replicates_K", r["rerun_K"])
        ]
        lines.append(
            f"{m:<6} D {pooled('fixed_D')} -> {pooled('rerun_D')};  "
            f"K {pooled('fixed_K')} -> {pooled('rerun_K')};  "
            f"D+K {100 * np.mean(both_f):.0f} % -> (repl {100 * np.mean(both_p):.0f} %) "
            f"{100 * np.mean(both_r):.0f} %;  "
            f"rerun {np.median([r['rerun_s'] for r in rows]):.0f} s median "
            f"({rows[0]['n_rerun'] + rows[0]['n_failed']} replicates)"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", choices=list(testbed.CASES), metavar="CASE")
    parser.add_argument("--methods", nargs="+", default=["fji", "mfji", "gom", "twin"])
    parser.add_argument("--fixed", type=int, default=1000, help="fixed-isolation replicates")
    parser.add_argument("--rerun", type=int, default=200, help="re-isolating replicates")
    parser.add_argument(
        "--rerun-for",
        nargs="+",
        default=[],
        metavar="METHOD=N",
        help="other re-isolating replicates for a method (an expensive one)",
    )
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--dir", type=Path, help="cache folder of the sessions (default: temp)")
    parser.add_argument("--json", type=Path, help="write the rows as JSON (after every case)")
    parser.add_argument("--table", type=Path, metavar="RESULTS.json")
    args = parser.parse_args()
    if args.table is not None:
        print(table(json.loads(args.table.read_text())))
        return
    per_method = {k: int(v) for k, v in (a.split("=") for a in args.rerun_for)}
    names = args.cases or list(testbed.CASES)
    results: dict[str, list[dict]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.dir or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        for name in names:
            path = case_file(testbed.CASES[name], folder)
            results[name] = []
            for m in args.methods:
                row = run_case(path, m, args.fixed, per_method.get(m, args.rerun), args.workers)
                results[name].append(row)
                print(
                    f"{name} {m}: rerun {row['rerun_s']:.0f} s, "
                    f"D {_cov(row['fixed_D'])}->{_cov(row['rerun_D'])}, "
                    f"K {_cov(row['fixed_K'])}->{_cov(row['rerun_K'])}",
                    file=sys.stderr,
                )
                if args.json is not None:
                    args.json.write_text(json.dumps(results, indent=1) + "\n")
    print(table(results))


if __name__ == "__main__":
    main()
