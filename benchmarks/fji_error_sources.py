"""Benchmark: where FJI's stiffness error comes from, and rFJI's cut-off rules.

FJI estimates the variational jerk as the zero-phase high-pass ``H`` of the
perturbed record's jerk ``j_p`` (section 2.2.1). With the simulated twin's jerk
``j_t`` (the same trial without the perturbation) the estimate splits into

    H(j_p) = H(j_p - j_t) + H(j_t)

the feedback seen through the filter (its *distortion*: what the high-pass
takes from the true response) plus the movement's *leak* (what it lets
through of the voluntary jerk). This script estimates D and K (eq 36-38) from

- ``twin``: the exact unperturbed movement (no isolation error),
- ``fji``: FJI as shipped,
- ``distortion``: ``H(j_p - j_t)`` as the feedback jerk (no leak),
- ``leak``: ``(j_p - j_t) + H(j_t)`` (the true response, undistorted, plus the leak),

and the Δx / Δu_ext NRMSE (against the twin, over T_est) of rFJI with its
cut-off rules (``residual_jerk.CUTOFF_RULES``) and with FJI's own cut-offs.
These are the measurements behind the choice of mFJI (it removes the
distortion) and of rFJI's residual cut-off rule (docs/residual-jerk-isolation.md).

Sessions as ``hapticlab validate``: the neuromechanical arm, run r of a
configuration uses seed ``seed + r``.

Usage:  python benchmarks/fji_error_sources.py [--config original,tmov1] [--runs 2] [--seed 0]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from hapticlab.analysis.conditioning import Kinematics, unperturbed_force
from hapticlab.analysis.estimation import estimate_dynamic, variational_dynamics
from hapticlab.analysis.isolation import (
    highpass_filtfilt,
    integrate_from_onset,
    twin_reference,
    unperturbed_from_feedback_jerk,
)
from hapticlab.analysis.metrics import nae, nrmse_per_sample
from hapticlab.analysis.pipeline import AnalysisConfig, analyze_session, samples
from hapticlab.analysis.residual_jerk import CUTOFF_RULES, residual_jerk_isolation
from hapticlab.analysis.summary import impedance_truth
from hapticlab.session import read_session
from hapticlab.sim.session import SimulationConfig, simulate_session
from hapticlab.validation.configurations import CONFIGURATIONS, select
from hapticlab.validation.study import arm_parameters


def _k_nae(result, unperturbed) -> float:
    """Mean NAE (%) of K11, K12, K22 with ``unperturbed`` as the estimated movement."""
    session, cfg = result.session, result.config
    ct = result.dynamic.conditioned
    vd = variational_dynamics(ct.window, unperturbed, session.arm.l1, session.arm.l2)
    dy = estimate_dynamic(
        vd,
        result.static_estimate.pi,
        samples(cfg.T_est_dynamic, session.sample_rate_hz),
        cfg.window_trials,
        cfg.solver,
        ct.lead,
    )
    _, K_true = impedance_truth(result)
    per = nae(K_true, dy.K).mean(axis=0) * 100
    return float(np.mean([per[0, 0], per[0, 1], per[1, 1]]))


def _nrmse(ct, unperturbed, sl) -> tuple[float, float]:
    """Mean NRMSE (%) of Δx and Δu_ext against the twin over ``sl``."""
    truth = twin_reference(ct).unperturbed[:, sl]
    meas = ct.window[:, sl]
    est = unperturbed[:, sl]
    out = []
    for k in ("x", "u_ext"):
        per = nrmse_per_sample(
            getattr(truth, k) - getattr(meas, k), getattr(est, k) - getattr(meas, k)
        )
        out.append(float(per.mean() * 100))
    return out[0], out[1]


def _twin_jerks(ct) -> list[np.ndarray]:
    """Whole-record jerk of each perturbed trial's twin, cut or padded to its length."""
    by_index = dict(zip(ct.up_index.tolist(), ct.up_jerk, strict=True))
    out = []
    for jp, tw in zip(ct.jerk, ct.twin, strict=True):
        jt = by_index[int(tw)][: jp.shape[0]]
        if jt.shape[0] < jp.shape[0]:  # the twin stopped first: at rest, jerk 0
            jt = np.vstack([jt, np.zeros((jp.shape[0] - jt.shape[0], 2))])
        out.append(jt)
    return out


def measure(config: str, seed: int, work: Path) -> dict:
    """K NAE (%) of the four estimates and Δx / Δu_ext NRMSE (%) of the rFJI variants, for
    one simulated session of ``config`` with ``seed`` (written to ``work``, then removed)."""
    sim = CONFIGURATIONS[config].apply(
        SimulationConfig(seed=seed, arm=arm_parameters("neuromechanical"))
    )
    path = work / f"{config}-{seed}.h5"
    simulate_session(path, sim, overwrite=True)
    session = read_session(path, with_truth=False)
    fji = analyze_session(session, AnalysisConfig(method="fji"))
    ct = fji.dynamic.conditioned
    app = session.apparatus
    cut = fji.dynamic.isolation.cutoff_hz
    sl = slice(ct.lead, ct.lead + samples(fji.config.T_est_dynamic, session.sample_rate_hz))

    jt = _twin_jerks(ct)
    dj = [p - t for p, t in zip(ct.jerk, jt, strict=True)]
    distortion = unperturbed_from_feedback_jerk(ct, dj, cut, app)
    leak_hp = highpass_filtfilt(jt, np.asarray(cut), 1.0 / ct.dt)
    fb = np.stack(
        [(h + d)[o : o + ct.n_window] for h, d, o in zip(leak_hp, dj, ct.window_start, strict=True)]
    )
    d_xdd, d_xd, d_x = integrate_from_onset(-fb, ct.dt)
    w = ct.window
    xd, xdd = w.xd + d_xd, w.xdd + d_xdd
    leak = Kinematics(w.x + d_x, xd, xdd, unperturbed_force(ct.mode, xd, xdd, app))

    k = {
        "twin": _k_nae(fji, twin_reference(ct).unperturbed),
        "fji": _k_nae(fji, fji.dynamic.isolation.unperturbed),
        "distortion": _k_nae(fji, distortion),
        "leak": _k_nae(fji, leak),
    }
    nr = {"fji": _nrmse(ct, fji.dynamic.isolation.unperturbed, sl)}
    for rule in CUTOFF_RULES:
        iso = residual_jerk_isolation(ct, app, cutoff_rule=rule)
        nr[f"rfji, rule {rule}"] = _nrmse(ct, iso.unperturbed, sl)
    iso = residual_jerk_isolation(ct, app, cutoff_hz=cut)
    nr["rfji, FJI's cut-offs"] = _nrmse(ct, iso.unperturbed, sl)
    path.unlink()
    return {"K": k, "nrmse": nr}


def main() -> None:
    """Run the configurations and print the means over runs."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default="original,tmov1")
    parser.add_argument("--runs", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for c in select(args.config):
            t0 = time.perf_counter()
            runs = [measure(c.name, args.seed + r, Path(tmp)) for r in range(args.runs)]
            print(
                f"\n{c.name}: {args.runs} run(s), seeds {args.seed}-{args.seed + args.runs - 1}, "
                f"{time.perf_counter() - t0:.0f} s"
            )
            print(
                "  K NAE %: "
                + ", ".join(f"{k} {np.mean([r['K'][k] for r in runs]):.1f}" for k in runs[0]["K"])
            )
            for name in runs[0]["nrmse"]:
                dx = np.mean([r["nrmse"][name][0] for r in runs])
                du = np.mean([r["nrmse"][name][1] for r in runs])
                print(f"  {name:22} NRMSE Δx {dx:.2f} %  Δu_ext {du:.2f} %")


if __name__ == "__main__":
    main()
