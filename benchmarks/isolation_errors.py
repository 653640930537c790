"""Why FJI's and mFJI's stiffness collapse on the independent test bed (issue 16 item 3).

For each named ``hapticlab.sim.testbed`` case prints:

- FJI's eq-24 cut-offs and its K NAE (%) with them and with fixed 1.5 Hz cut-offs
  (``--cutoff 1.5 1.5``): is the cut-off rule the cause?
- for fji, mfji, gom and the twin-free part of every reference, the error of the
  isolated unperturbed acceleration against the twin over the estimation
  interval, split into its mean over trials (``bias``, what a better common
  reference could remove) and the rest (``trial``, particular to each trial),
  in m/s^2 RMS;
- ``torque ratio``: the RMS of (M_adm + M_handle) times that per-trial
  acceleration error, against the RMS of the stiffness force of the response
  (the endpoint stiffness times Delta x, the twin's) over the interval: the
  size of the torque error the least squares of eq 38 must put somewhere;
- the K NAE of every method with it (jfit: the per-trial error fitted as a
  nuisance torque ramp, docs/robustness.md).

Usage:  python benchmarks/isolation_errors.py [--cases base bell ...] [--dir CACHE]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

from hapticlab.analysis.metrics import nae
from hapticlab.analysis.pipeline import AnalysisConfig, analyze_session, samples
from hapticlab.analysis.summary import impedance_truth
from hapticlab.model.kinematics import endpoint_impedance, inverse_kinematics
from hapticlab.session import read_session
from hapticlab.sim import testbed

sys.path.insert(0, str(Path(__file__).parent))
from robustness import case_file  # noqa: E402  (the same cached sessions)

METHODS = ("fji", "mfji", "gom", "jfit")


def k_nae(result) -> float:
    _, K_true = impedance_truth(result)
    e = nae(K_true, result.dynamic_estimate.K).mean(axis=0) * 100
    return float(np.mean([e[0, 0], e[0, 1], e[1, 1]]))


def study(path: Path) -> list[str]:
    session = read_session(path)
    fs = session.sample_rate_hz
    fixed = analyze_session(session, AnalysisConfig(method="fji", cutoff_hz=[1.5, 1.5]))
    lines = []
    for m in METHODS:
        r = analyze_session(session, AnalysisConfig(method=m))
        ct = r.dynamic.conditioned
        sl = slice(ct.lead, ct.lead + samples(r.config.T_est_dynamic, fs))
        twin = ct.twin_window
        err = (r.dynamic.isolation.unperturbed.xdd - twin.xdd)[:, sl]
        bias = err.mean(axis=0)
        trial = err - bias
        M_a = session.apparatus.M_adm + session.apparatus.M_handle
        f_err = np.einsum("ij,ntj->nti", M_a, trial)
        _, K_true = impedance_truth(r)
        q = inverse_kinematics(ct.window.x[:, ct.lead], session.arm.l1, session.arm.l2)
        K_x = endpoint_impedance(K_true[0], q, session.arm.l1, session.arm.l2)
        dx = (twin.x - ct.window.x)[:, sl]
        f_k = np.einsum("nij,ntj->nti", K_x, dx)
        ratio = np.sqrt((f_err**2).mean()) / np.sqrt((f_k**2).mean())
        note = ""
        if m == "fji":
            note = f"  cut-offs {np.round(r.cutoff_hz, 2)} Hz; K NAE at 1.5 Hz {k_nae(fixed):.1f} %"
        lines.append(
            f"  {m:<5} K NAE {k_nae(r):6.1f} %  xdd error bias {np.sqrt((bias**2).mean()):.4f} "
            f"trial {np.sqrt((trial**2).mean()):.4f} m/s^2  torque ratio {ratio:.2f}{note}"
        )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--cases", nargs="+", choices=list(testbed.CASES), default=list(testbed.QUICK)
    )
    parser.add_argument("--dir", type=Path, help="cache folder of the sessions (default: temp)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.dir or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        for name in args.cases:
            print(name, flush=True)
            for line in study(case_file(testbed.CASES[name], folder)):
                print(line, flush=True)


if __name__ == "__main__":
    main()
