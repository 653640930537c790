"""Where the exact isolation's damping bias on the test bed came from (issue 16 item 4).

With the unperturbed twin as reference (``--method twin``) the test bed gave D
1-2 % low, more at a shorter T_est, and K exact. This script shows the cause:
the bed held the perturbation force over each RK4 step
(``testbed.Case.force_hold=True``, the bed before 2026-12-25) and recorded each
step's first value, so the kinematics respond to a staircase that the
recorded force samples lead by half an integration step (50 µs at 1 kHz
records). For one case it writes the session both ways and prints twin's
signed errors of D and K (%) at two estimation intervals, and for the held
session also with the recorded force delayed by that half step
(``Apparatus.force_delay_s = -h/2``, read by the conditioning's force
alignment): the delay removes the bias the held force causes, and the bed
with the force at the stages' times (``force_hold=False``, now the default)
has none to remove.

Usage:  python benchmarks/testbed_force_hold.py [--case base] [--t-est 0.115 0.06]
"""

from __future__ import annotations

import argparse
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from hapticlab.analysis.pipeline import AnalysisConfig, analyze_session
from hapticlab.analysis.summary import result_summary
from hapticlab.session import read_session
from hapticlab.sim import testbed


def twin_errors(session, T_est: float) -> tuple[np.ndarray, np.ndarray]:
    """Signed errors of twin's D (4) and K (3 distinct), % of the truth."""
    r = analyze_session(session, AnalysisConfig(method="twin", T_est_dynamic=T_est))
    s = result_summary(r)
    D_t, K_t = np.array(s["truth"]["D_q"]), np.array(s["truth"]["K_q"])
    d = (r.D_q / D_t - 1.0).ravel() * 100
    k = (r.K_q / K_t - 1.0)[np.triu_indices(2)] * 100
    return d, k


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", default="base", choices=list(testbed.CASES))
    parser.add_argument("--t-est", type=float, nargs="+", default=[0.115, 0.06])
    args = parser.parse_args()
    case = testbed.CASES[args.case]
    step = 1.0 / (case.sample_rate_hz * testbed.substeps(case.sample_rate_hz))
    print(f"case {case.name}: records {case.sample_rate_hz:g} Hz, RK4 step {step * 1e6:.0f} us")
    print(f"{'force':<34}{'T_est':>7}  D11..D22 error %              K11 K12 K22 error %")
    with tempfile.TemporaryDirectory() as tmp:
        for hold in (True, False):
            path = testbed.write_case(replace(case, force_hold=hold), Path(tmp) / f"{hold}.h5")
            session = read_session(path, with_truth=True)
            variants = [("held over the step" if hold else "at the stages' times", session)]
            if hold:
                delayed = replace(
                    session, apparatus=replace(session.apparatus, force_delay_s=-step / 2)
                )
                variants.append(("held, recorded force delayed h/2", delayed))
            for label, s in variants:
                for T in args.t_est:
                    d, k = twin_errors(s, T)
                    print(
                        f"{label:<34}{T * 1e3:>5.0f} ms  {np.array2string(d, precision=2):<30}"
                        f"{np.array2string(k, precision=2)}"
                    )


if __name__ == "__main__":
    main()
