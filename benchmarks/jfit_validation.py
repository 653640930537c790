"""jfit against mFJI, FJI and GOM on hapticlab's validation-study sessions (issue 16 item 3).

Simulates the validation study's sessions (``hapticlab.validation.study``:
the configurations of Tables 1A-D, the neuromechanical arm by default) and
analyses each with the methods, printing per configuration the NAE (%) of D
and K (mean over the elements; mean over the sliding windows as ``hapticlab
analyze`` reports it) and the NRMSE (%, eq 42) of the isolated Delta x and
Delta u_ext against the twin, averaged over the runs; then every row and
column where jfit is worse than mFJI.

Usage:  python benchmarks/jfit_validation.py [--config original tmov1 ...] [--runs N]
                                             [--seed S] [--arm neuromechanical|linear]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from hapticlab.analysis.isolation import twin_reference
from hapticlab.analysis.metrics import nae, nrmse_per_sample
from hapticlab.analysis.pipeline import AnalysisConfig, analyze_session, samples
from hapticlab.analysis.summary import impedance_truth
from hapticlab.session import read_session
from hapticlab.sim.session import SimulationConfig, simulate_session
from hapticlab.validation.configurations import CONFIGURATIONS
from hapticlab.validation.study import arm_parameters

METHODS = ("fji", "mfji", "gom", "jfit")


def errors(session, method: str) -> dict:
    """NAE of D, K and NRMSE of Delta x, Delta u_ext of one method on one session, in %."""
    result = analyze_session(session, AnalysisConfig(method=method))
    D_true, K_true = impedance_truth(result)
    nD = nae(D_true, result.dynamic_estimate.D).mean(axis=0) * 100
    nK = nae(K_true, result.dynamic_estimate.K).mean(axis=0) * 100
    ct = result.dynamic.conditioned
    sl = slice(ct.lead, ct.lead + samples(result.config.T_est_dynamic, session.sample_rate_hz))
    truth = twin_reference(ct).unperturbed[:, sl]
    est = result.dynamic.isolation.unperturbed[:, sl]
    meas = ct.window[:, sl]
    out = {"D": float(nD.mean()), "K": float(np.mean([nK[0, 0], nK[0, 1], nK[1, 1]]))}
    for k in ("x", "u_ext"):
        per = nrmse_per_sample(
            getattr(truth, k) - getattr(meas, k), getattr(est, k) - getattr(meas, k)
        )
        out[k] = float(per.mean() * 100)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--config", nargs="+", default=list(CONFIGURATIONS), choices=list(CONFIGURATIONS)
    )
    parser.add_argument("--runs", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--arm", default="neuromechanical", choices=("neuromechanical", "linear"))
    args = parser.parse_args()
    print(
        f"{'config':<10}{'method':<7}{'D %':>7}{'K %':>7}{'dx %':>7}{'du %':>7}  ({args.runs} runs)"
    )
    worse = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.config:
            rows = {m: [] for m in METHODS}
            for run in range(args.runs):
                config = CONFIGURATIONS[name].apply(
                    SimulationConfig(seed=args.seed + run, arm=arm_parameters(args.arm))
                )
                path = Path(tmp) / f"{name}-{run}.h5"
                simulate_session(path, config)
                session = read_session(path)
                for m in METHODS:
                    rows[m].append(errors(session, m))
                path.unlink()
            for m in METHODS:
                mean = {k: np.mean([r[k] for r in rows[m]]) for k in ("D", "K", "x", "u_ext")}
                print(
                    f"{name:<10}{m:<7}{mean['D']:7.1f}{mean['K']:7.1f}{mean['x']:7.1f}"
                    f"{mean['u_ext']:7.1f}",
                    flush=True,
                )
                rows[m] = mean
            for k in ("D", "K", "x", "u_ext"):
                if rows["jfit"][k] > rows["mfji"][k]:
                    worse.append(
                        f"{name} {k}: jfit {rows['jfit'][k]:.1f} > mfji {rows['mfji'][k]:.1f}"
                    )
    print("\njfit worse than mFJI:", "; ".join(worse) if worse else "in no row")


if __name__ == "__main__":
    main()
