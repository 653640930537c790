"""Measure FJI, GOM and the anchored variants on validation configurations.

usage: nice -n 19 /work/venv/bin/python experiment.py CONFIGS RUNS [--arm neuromechanical] [--seed 0]
One process, sequential. Per-run JSON in /tmp/iso7/results/<arm>/runs/.
Seeds as `hapticlab validate`: run r of every configuration uses seed + r.
"""
import argparse, dataclasses, json, os, sys, time
from pathlib import Path

import hapticlab.analysis
hapticlab.analysis.__path__.append("/tmp/iso7/proposed/hapticlab/analysis")
import numpy as np

from hapticlab.analysis import anchored as A
from hapticlab.analysis.conditioning import Kinematics, _window_kinematics
from hapticlab.analysis.estimation import estimate_dynamic, variational_dynamics
from hapticlab.analysis.isolation import (
    feedback_jerk_isolation, highpass_filtfilt, integrate_from_onset, twin_reference, _with_force)
from hapticlab.analysis.metrics import nae, nrmse_per_sample
from hapticlab.analysis.pipeline import (
    AnalysisConfig, AnalysisResult, TaskAnalysis, analyze_session, samples)
from hapticlab.analysis.summary import impedance_truth
from hapticlab.session import read_session
from hapticlab.sim.session import SimulationConfig, simulate_session
from hapticlab.validation.configurations import CONFIGURATIONS, select
from hapticlab.validation.study import arm_parameters

KEYS = ("x", "xd", "xdd", "u_ext")


def ms(v):
    v = np.asarray(v, float)
    return [float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0]


def scores(ct, iso, sl):
    truth = twin_reference(ct).unperturbed[:, sl]
    est = iso.unperturbed[:, sl]
    meas = ct.window[:, sl]
    out = {}
    for k in KEYS:
        per = nrmse_per_sample(getattr(truth, k) - getattr(meas, k), getattr(est, k) - getattr(meas, k)) * 100
        out[k] = ms(per.mean(axis=1))
    return out


def dyn_estimate(session, base: AnalysisResult, ct, iso, name):
    cfg = dataclasses.replace(base.config, method=name)
    vd = variational_dynamics(ct.window, iso.unperturbed, session.arm.l1, session.arm.l2)
    dy = estimate_dynamic(vd, base.static_estimate.pi, samples(cfg.T_est_dynamic, session.sample_rate_hz),
                          cfg.window_trials, cfg.solver, ct.lead)
    return AnalysisResult(session, cfg, base.static, TaskAnalysis(ct, iso, vd), base.static_estimate, dy)


def nae_of(result):
    D_true, K_true = impedance_truth(result)
    dy = result.dynamic_estimate
    nK = nae(K_true, dy.K) * 100
    nD = nae(D_true, dy.D) * 100
    return {"K": np.ravel(nK.mean(0)).tolist(), "K_sd": np.ravel(nK.std(0, ddof=1)).tolist(),
            "D": np.ravel(nD.mean(0)).tolist(), "K_hat": np.ravel(dy.K.mean(0)).tolist(),
            "K_true": np.ravel(K_true.mean(0)).tolist()}


def null_calibration(session, ct, al, res, cut_fji, cut_rfji, sl):
    """Unperturbed trials with a pseudo-onset at their trigger crossing: true Delta = 0."""
    up = [t for t in session.trials("dynamic") if not t.perturbed]
    pseudo = np.ceil(al.crossing - 1e-9).astype(int)
    win, _ = _window_kinematics(up, session, pseudo - ct.lead, ct.n_window, ct.sg_window)
    ctn = dataclasses.replace(
        ct, index=al.index, onset=pseudo, angle=np.full(len(up), np.nan), block=np.zeros(len(up), int),
        posture=np.full((len(up), 2), np.nan), twin=al.index.copy(),  # twin = itself: left out of its own mean
        window=win, u_pert=np.zeros_like(win.x), jerk=ct.up_jerk, twin_window=None)
    app = session.apparatus
    partner = {int(t): i for i, t in enumerate(ct.twin)}  # unperturbed index -> perturbed trial sharing its noise
    est = {}
    est["fji"] = feedback_jerk_isolation(ctn, app, cut_fji).unperturbed
    # GOM: own onset value + mean unbiased dynamics of the perturbed trials (partner left out)
    w = ct.window
    ub = {k: getattr(w, k) - getattr(w, k)[:, :1] for k in ("x", "xd", "xdd")}
    g = {}
    for k in ("x", "xd", "xdd"):
        tot = ub[k].sum(0)
        rows = []
        for m, ix in enumerate(al.index):
            p = partner.get(int(ix))
            mean = (tot - ub[k][p]) / (w.x.shape[0] - 1) if p is not None else tot / w.x.shape[0]
            rows.append(getattr(win, k)[m, :1] + mean)
        g[k] = np.stack(rows)
    est["gom"] = _with_force(ctn, g["x"], g["xd"], g["xdd"], app)
    est["anc"] = A.anchored_reference(ctn, app, al, al.crossing, "unperturbed", 2).unperturbed
    ref = Kinematics(*(np.broadcast_to(getattr(w, k).mean(0, keepdims=True), win.x.shape) for k in KEYS))
    a = A.anchor(ref, win, ct.dt, 2)
    est["ancg"] = _with_force(ctn, a.x, a.xd, a.xdd, app)
    hp = highpass_filtfilt(res.unperturbed, np.asarray(cut_rfji), 1.0 / ct.dt)
    jfb = np.stack([h[o: o + ct.n_window] for h, o in zip(hp, ctn.window_start)])
    dxdd, dxd, dx = integrate_from_onset(-jfb, ct.dt)
    est["rfji"] = _with_force(ctn, win.x + dx, win.xd + dxd, win.xdd + dxdd, app)
    out = {}
    for name, e in est.items():
        out[name] = {}
        for k in KEYS:
            err = (getattr(e, k) - getattr(win, k))[:, sl]  # estimated Delta; truth 0
            out[name][k] = {
                "rms": np.sqrt((err ** 2).mean((0, 1))).tolist(),
                "bias": err.mean((0, 1)).tolist(),
                "bias_se": (err.mean(1).std(0, ddof=1) / np.sqrt(err.shape[0])).tolist(),
                "rms_t": np.sqrt((err ** 2).mean(0))[::20].tolist(),
            }
    # scale of the true variational signals of the perturbed trials
    tw = twin_reference(ct).unperturbed
    out["signal_rms"] = {k: np.sqrt(((getattr(tw, k) - getattr(ct.window, k))[:, sl] ** 2).mean((0, 1))).tolist()
                         for k in KEYS}
    return out


def run(config, r, seed, arm, out_dir):
    path = out_dir / "runs" / f"{config}-run{r:02d}.json"
    if path.exists():
        return json.loads(path.read_text())
    t0 = time.perf_counter()
    cfg = CONFIGURATIONS[config].apply(SimulationConfig(seed=seed + r, arm=arm_parameters(arm)))
    h5 = Path("/tmp/iso7/work") / f"{arm}-{config}-{r}.h5"
    simulate_session(h5, cfg, overwrite=True)
    t_sim = time.perf_counter() - t0
    session = read_session(h5, with_truth=False)
    fs = session.sample_rate_hz
    out = {"configuration": config, "run": r, "seed": seed + r, "arm": arm, "nrmse": {}, "nae": {}, "cutoff": {}}
    base = analyze_session(session, AnalysisConfig(method="fji"))
    ct = base.dynamic.conditioned
    sl = slice(ct.lead, ct.lead + samples(base.config.T_est_dynamic, fs))
    results = {"fji": base, "gom": analyze_session(session, AnalysisConfig(method="gom"))}
    out["cutoff"]["fji"] = base.cutoff_hz.tolist()
    al = A.align_unperturbed(session, ct)
    cr = A.perturbed_crossings(session, ct)
    app = session.apparatus
    results["anc"] = dyn_estimate(session, base, ct, A.anchored_reference(ct, app, al, cr, "unperturbed", 2), "anc")
    results["anc1"] = dyn_estimate(session, base, ct, A.anchored_reference(ct, app, al, cr, "unperturbed", 1), "anc1")
    results["ancg"] = dyn_estimate(session, base, ct, A.anchored_reference(ct, app, al, cr, "perturbed", 2), "ancg")
    res = A.residual_jerks(ct, al, cr)
    iso_r, _ = A.residual_jerk_isolation(ct, app, res)
    results["rfji"] = dyn_estimate(session, base, ct, iso_r, "rfji")
    out["cutoff"]["rfji"] = iso_r.cutoff_hz.tolist()
    for name, result in results.items():
        out["nrmse"][name] = scores(ct, result.dynamic.isolation, sl)
        out["nae"][name] = nae_of(result)
    out["null"] = null_calibration(session, ct, al, res, base.cutoff_hz, iso_r.cutoff_hz, sl)
    out["elapsed_s"] = time.perf_counter() - t0
    out["sim_s"] = t_sim
    os.remove(h5)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out))
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("configs")
    ap.add_argument("runs", type=int)
    ap.add_argument("--arm", default="neuromechanical")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    out_dir = Path("/tmp/iso7/results") / a.arm
    for r in range(a.runs):  # run-major: every configuration gets run r before run r+1
        for c in select(a.configs):
            o = run(c.name, r, a.seed, a.arm, out_dir)
            n = o["nrmse"]
            print(f"{c.name} run{r} {o['elapsed_s']:.0f}s  dx fji {n['fji']['x'][0]:.2f} gom {n['gom']['x'][0]:.2f} "
                  f"anc {n['anc']['x'][0]:.2f} rfji {n['rfji']['x'][0]:.2f} | du fji {n['fji']['u_ext'][0]:.2f} "
                  f"gom {n['gom']['u_ext'][0]:.2f} anc {n['anc']['u_ext'][0]:.2f} rfji {n['rfji']['u_ext'][0]:.2f}", flush=True)
