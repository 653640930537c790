"""Inverse-variance fusion of rfji (or fji) and anc with per-sample weights from null trials.
usage: fuse.py CONFIGS RUN  (neuromechanical, seed = RUN; same sessions as experiment.py)"""
import sys, json, time
sys.path.insert(0, "/tmp/iso7/scripts")
import experiment as E
import numpy as np
from pathlib import Path
from hapticlab.analysis import anchored as A
from hapticlab.analysis.isolation import _with_force, feedback_jerk_isolation, highpass_filtfilt, integrate_from_onset
from hapticlab.analysis.pipeline import AnalysisConfig, analyze_session, samples
from hapticlab.session import read_session
from hapticlab.sim.session import SimulationConfig, simulate_session
from hapticlab.validation.configurations import CONFIGURATIONS, select
from hapticlab.validation.study import arm_parameters

def weights(ef, ea):
    """per-sample, per-axis weight on ef minimising var(w ef + (1-w) ea); (W, 2)."""
    vf, va = (ef**2).mean(0), (ea**2).mean(0)
    cfa = (ef*ea).mean(0)
    den = vf + va - 2*cfa
    w = np.where(den > 0, (va - cfa) / np.where(den > 0, den, 1), 0.5)
    return np.clip(w, 0, 1)

out = {}
for c in select(sys.argv[1]):
    r = int(sys.argv[2])
    h5 = Path(f"/tmp/iso7/work/fuse-{c.name}.h5")
    simulate_session(h5, CONFIGURATIONS[c.name].apply(SimulationConfig(seed=r, arm=arm_parameters("neuromechanical"))), overwrite=True)
    s = read_session(h5, with_truth=False)
    base = analyze_session(s, AnalysisConfig(method="fji")); ct = base.dynamic.conditioned
    sl = slice(ct.lead, ct.lead + samples(0.115, s.sample_rate_hz))
    al = A.align_unperturbed(s, ct); cr = A.perturbed_crossings(s, ct); app = s.apparatus
    res = A.residual_jerks(ct, al, cr)
    iso_r, _ = A.residual_jerk_isolation(ct, app, res)
    iso_a = A.anchored_reference(ct, app, al, cr)
    iso_f = base.dynamic.isolation
    null = A.null_task(s, ct, al)
    nul_a = A.anchored_reference(null, app, al, al.crossing).unperturbed
    nul_f = feedback_jerk_isolation(null, app, base.cutoff_hz).unperturbed
    hp = highpass_filtfilt(res.unperturbed, iso_r.cutoff_hz, 1 / ct.dt)
    jfb = np.stack([h[o: o + ct.n_window] for h, o in zip(hp, null.window_start)])
    dxdd, dxd, dx = integrate_from_onset(-jfb, ct.dt)
    nul_r = {"x": null.window.x + dx, "xd": null.window.xd + dxd, "xdd": null.window.xdd + dxdd}
    row = {}
    for fname, iso_x, nul_x in (("fji+anc", iso_f, nul_f), ("rfji+anc", iso_r, nul_r)):
        fused = {}
        for k in ("x", "xd", "xdd"):
            ex = (nul_x[k] if isinstance(nul_x, dict) else getattr(nul_x, k)) - getattr(null.window, k)
            ea = getattr(nul_a, k) - getattr(null.window, k)
            w = weights(ex, ea)[None]
            fused[k] = w * getattr(iso_x.unperturbed, k) + (1 - w) * getattr(iso_a.unperturbed, k)
            if k == "x":
                row[f"{fname} w_x(mid,end)"] = [w[0, sl.start + (sl.stop - sl.start)//2].tolist(), w[0, sl.stop - 1].tolist()]
        iso = A.Isolation(fname, _with_force(ct, fused["x"], fused["xd"], fused["xdd"], app))
        res_ = E.dyn_estimate(s, base, ct, iso, fname)
        row[fname] = {"nrmse": E.scores(ct, iso, sl), "K": float(np.mean(np.array(E.nae_of(res_)["K"])[[0, 1, 3]]))}
    for name, iso in (("fji", iso_f), ("rfji", iso_r), ("anc", iso_a)):
        res_ = E.dyn_estimate(s, base, ct, iso, name)
        row[name] = {"nrmse": E.scores(ct, iso, sl), "K": float(np.mean(np.array(E.nae_of(res_)["K"])[[0, 1, 3]]))}
    out[c.name] = row
    h5.unlink()
    print(c.name, {m: (round(v["nrmse"]["x"][0], 2), round(v["nrmse"]["u_ext"][0], 2), round(v["K"], 1)) for m, v in row.items() if isinstance(v, dict) and "K" in v},
          {m: v for m, v in row.items() if "w_x" in m}, flush=True)
Path(f"/tmp/iso7/results/fusion-run{sys.argv[2]}.json").write_text(json.dumps(out))
