"""Robustness of every isolation method on the independent test bed (issue 16).

Generates the sessions of ``hapticlab.sim.testbed.CASES`` (cached by case in a
folder), runs ``hapticlab analyze FILE --method M --json OUT`` on each with
every method, and prints one table: case x method with the NAE (%) of pi, D
and K (mean over the elements: the three of pi, the four of D, the three
distinct of K), the interval coverage (fraction of the D and K elements whose
bootstrap interval holds the truth), the warning codes and, for a run that
stopped, its exit code and error line. A summary per method follows.

Usage:  python benchmarks/robustness.py [--quick] [--cases A B ...] [--methods fji mfji ...]
                                        [--dir CACHE] [--bootstrap N] [--json OUT.json]
        python benchmarks/robustness.py --table OUT.json   (the table of a saved run)
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict
from hashlib import sha1
from pathlib import Path

import numpy as np

from hapticlab.sim import testbed

METHODS = ("fji", "rfji", "afji", "mfji", "jfit", "gom", "erd", "twin")
RUN_CLI = "import sys; from hapticlab.cli import main; sys.exit(main())"


def case_file(case: testbed.Case, folder: Path) -> Path:
    """The cached session of ``case`` (the name holds a hash of its parameters)."""
    tag = sha1(json.dumps(asdict(case), sort_keys=True).encode()).hexdigest()[:8]
    path = folder / f"{case.name}-{tag}.h5"
    if not path.exists():
        testbed.write_case(case, path)
    return path


def _covered(ci: list | None, truth: list | None, elements: list[tuple[int, int]]) -> list[bool]:
    if ci is None or truth is None:
        return []
    ci, truth = np.asarray(ci), np.asarray(truth)
    return [bool(ci[i, j, 0] <= truth[i, j] <= ci[i, j, 1]) for i, j in elements]


def run_one(path: Path, method: str, n_boot: int, folder: Path) -> dict:
    """``hapticlab analyze`` of one file with one method; the row of the table."""
    out = folder / f"{path.stem}-{method}.json"
    cmd = [sys.executable, "-c", RUN_CLI, "analyze", str(path), "--method", method]
    cmd += ["--json", str(out), "--bootstrap", str(n_boot)]
    t0 = time.perf_counter()
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    row: dict = {"method": method, "rc": run.returncode, "seconds": time.perf_counter() - t0}
    if run.returncode != 0:
        lines = [ln for ln in run.stderr.strip().splitlines() if ln.strip()]
        row["error"] = lines[-1] if lines else f"exit {run.returncode}"
        return row
    s = json.loads(out.read_text())
    nae, truth = s.get("nae") or {}, s.get("truth") or {}
    row["pi"] = float(np.mean(nae["pi"])) if nae.get("pi") else None
    D = nae.get("D_q")
    K = nae.get("K_q")
    row["D"] = float(np.mean(D)) if D is not None else None
    row["K"] = float(np.mean([K[0][0], K[0][1], K[1][1]])) if K is not None else None
    row["cov_D"] = _covered(s.get("D_ci"), truth.get("D_q"), [(0, 0), (0, 1), (1, 0), (1, 1)])
    row["cov_K"] = _covered(s.get("K_ci"), truth.get("K_q"), [(0, 0), (0, 1), (1, 1)])
    row["warnings"] = sorted({w["code"] for w in s.get("warnings") or []})
    row["cutoff_hz"] = s.get("cutoff_hz")
    return row


def _fmt(v: float | None, width: int = 7) -> str:
    return f"{v:>{width}.1f}" if v is not None and np.isfinite(v) else f"{'-':>{width}}"


def _cov(flags: list[bool]) -> str:
    return f"{sum(flags)}/{len(flags)}" if flags else "-"


def table(results: dict[str, list[dict]]) -> str:
    """The case x method table and the per-method summary as text."""
    lines = [
        f"{'case':<14}{'method':<7}{'pi %':>7}{'D %':>7}{'K %':>7}{'cov D':>7}{'cov K':>7}"
        "  warnings / error"
    ]
    for case, rows in results.items():
        for r in rows:
            if r["rc"] != 0:
                note = f"STOPS (exit {r['rc']}): {r['error']}"
                lines.append(f"{case:<14}{r['method']:<7}" + f"{'-':>7}" * 5 + f"  {note}")
                continue
            note = ", ".join(r["warnings"]) or ""
            lines.append(
                f"{case:<14}{r['method']:<7}{_fmt(r['pi'])}{_fmt(r['D'])}{_fmt(r['K'])}"
                f"{_cov(r['cov_D']):>7}{_cov(r['cov_K']):>7}  {note}".rstrip()
            )
    lines += [
        "",
        "per method over the cases: stops; median (max) D and K NAE %; K NAE <= 20 %;"
        " interval coverage D, K",
    ]
    methods = list(dict.fromkeys(r["method"] for rows in results.values() for r in rows))
    for m in methods:
        rows = [r for rs in results.values() for r in rs if r["method"] == m]
        ok = [r for r in rows if r["rc"] == 0]
        D = np.array([r["D"] for r in ok if r["D"] is not None])
        K = np.array([r["K"] for r in ok if r["K"] is not None])
        cd = [f for r in ok for f in r["cov_D"]]
        ck = [f for r in ok for f in r["cov_K"]]

        def med(a: np.ndarray) -> str:
            return f"{np.median(a):.1f} ({a.max():.1f})" if a.size else "-"

        lines.append(
            f"{m:<6} stops {len(rows) - len(ok)}/{len(rows)}; D {med(D)}; K {med(K)}; "
            f"K<=20% {int((K <= 20).sum())}/{K.size}; coverage D {_cov(cd)}, K {_cov(ck)}"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", choices=list(testbed.CASES), metavar="CASE")
    parser.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS))
    parser.add_argument("--quick", action="store_true", help="a few cases, 50 bootstrap replicates")
    parser.add_argument("--bootstrap", type=int, help="replicates (default 200, quick 50)")
    parser.add_argument("--dir", type=Path, help="cache folder of the sessions (default: temp)")
    parser.add_argument("--json", type=Path, help="write the rows as JSON")
    parser.add_argument(
        "--table", type=Path, metavar="RESULTS.json", help="only print the table of a --json file"
    )
    args = parser.parse_args()
    if args.table is not None:
        print(table(json.loads(args.table.read_text())))
        return
    names = args.cases or (list(testbed.QUICK) if args.quick else list(testbed.CASES))
    n_boot = args.bootstrap if args.bootstrap is not None else (50 if args.quick else 200)
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.dir or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        results: dict[str, list[dict]] = {}
        for name in names:
            t0 = time.perf_counter()
            try:
                path = case_file(testbed.CASES[name], folder)
            except (RuntimeError, ValueError) as exc:  # the test bed's own failure, not analyze's
                print(f"{name}: no session: {exc}", file=sys.stderr)
                continue
            print(
                f"{name}: session {path.name} ({time.perf_counter() - t0:.0f} s)", file=sys.stderr
            )
            results[name] = [run_one(path, m, n_boot, Path(tmp)) for m in args.methods]
            if args.json is not None:  # after every case, so a cut run keeps what it did
                args.json.write_text(json.dumps(results, indent=1) + "\n")
    print(f"{len(names)} cases x {len(args.methods)} methods, bootstrap {n_boot} replicates\n")
    print(table(results))


if __name__ == "__main__":
    main()
