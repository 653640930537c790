"""Aggregate /tmp/iso7/results/<arm>/runs/*.json into the comparison tables (markdown)."""
import json, sys
from collections import defaultdict
from pathlib import Path
import numpy as np

arm = sys.argv[1] if len(sys.argv) > 1 else "neuromechanical"
runs = [json.loads(p.read_text()) for p in sorted(Path(f"/tmp/iso7/results/{arm}/runs").glob("*.json"))]
order = ["original", "tmov1", "tmov3", "fcn1", "fcn3", "alpha5", "alpha20"]
by = defaultdict(list)
for r in runs:
    by[r["configuration"]].append(r)
M = ["fji", "gom", "anc", "ancg", "rfji", "anc1"]
lines = [f"arm {arm}; runs per configuration: " + ", ".join(f"{c} {len(by[c])}" for c in order if c in by), ""]

def cross(c, m, k):  # mean of within-run means, mean of within-run SDs
    a = np.array([r["nrmse"][m][k] for r in by[c]])
    return a[:, 0].mean(), a[:, 1].mean()

for k, label in (("x", "Δx"), ("xd", "Δẋ"), ("xdd", "Δẍ"), ("u_ext", "Δu_ext")):
    lines.append(f"NRMSE % of {label}: cross-run mean of within-run mean (mean of within-run SD); * = best of fji/gom/anc/rfji")
    lines.append("| config | " + " | ".join(M) + " | anc ≤ min(fji,gom)? | rfji ≤ min? |")
    lines.append("|---" * (len(M) + 3) + "|")
    for c in order:
        if c not in by: continue
        v = {m: cross(c, m, k) for m in M}
        best = min(("fji", "gom", "anc", "rfji"), key=lambda m: v[m][0])
        cells = [f"{v[m][0]:.2f} ({v[m][1]:.2f})" + ("*" if m == best else "") for m in M]
        mn = min(v["fji"][0], v["gom"][0])
        lines.append(f"| {c} | " + " | ".join(cells) + f" | {'yes' if v['anc'][0] <= mn else 'NO'} | {'yes' if v['rfji'][0] <= mn else 'NO'} |")
    lines.append("")
lines.append("K NAE % (mean over K11, K12, K22 of the mean over windows; cross-run mean [min-max over runs]); D NAE mean")
lines.append("| config | " + " | ".join(f"K {m}" for m in M) + " | " + " | ".join(f"D {m}" for m in ("fji", "gom", "anc", "rfji")) + " |")
lines.append("|---" * (len(M) + 5) + "|")
for c in order:
    if c not in by: continue
    cells = []
    for m in M:
        per = [np.mean(np.array(r["nae"][m]["K"])[[0, 1, 3]]) for r in by[c]]
        cells.append(f"{np.mean(per):.1f} [{min(per):.1f}-{max(per):.1f}]")
    dcells = [f"{np.mean([np.mean(np.array(r['nae'][m]['D'])[[0,1,3]]) for r in by[c]]):.1f}" for m in ("fji", "gom", "anc", "rfji")]
    lines.append(f"| {c} | " + " | ".join(cells) + " | " + " | ".join(dcells) + " |")
lines.append("")
lines.append("K NAE % per element, original configuration (K11, K12, K22)")
for m in M:
    if "original" in by:
        a = np.array([r["nae"][m]["K"] for r in by["original"]]).mean(0)
        lines.append(f"- {m}: K11 {a[0]:.1f}, K12 {a[1]:.1f}, K22 {a[3]:.1f}")
lines.append("")
lines.append("Cut-offs Hz (axis 1, axis 2): fji vs rfji, cross-run mean")
for c in order:
    if c not in by: continue
    f = np.array([r["cutoff"]["fji"] for r in by[c]]).mean(0); g = np.array([r["cutoff"]["rfji"] for r in by[c]]).mean(0)
    lines.append(f"- {c}: fji [{f[0]:.2f}, {f[1]:.2f}], rfji [{g[0]:.2f}, {g[1]:.2f}]")
lines.append("")
NM = ["fji", "gom", "anc", "ancg", "rfji"]
units = {"x": ("µm", 1e6), "xd": ("mm/s", 1e3), "xdd": ("m/s²", 1), "u_ext": ("N", 1)}
lines.append("Null trials (unperturbed, pseudo-onset at trigger crossing; truth Δ = 0): RMS error over the 115 ms interval, per axis "
             "(ax1/ax2), cross-run mean; in brackets RMS error / RMS of the true Δ of the perturbed trials in %; bias = mean error / its SE")
for c in order:
    if c not in by: continue
    lines.append(f"\n{c}:")
    lines.append("| method | " + " | ".join(f"{k} RMS [{units[k][0]}]" for k in KEYS) + " | bias/SE x ax1, ax2 |" if False else "| method | Δx RMS µm | Δẋ RMS mm/s | Δẍ RMS m/s² | Δu_ext RMS N | Δx bias/SE (ax1, ax2) |")
    lines.append("|---|---|---|---|---|---|")
    for m in NM:
        cells = []
        for k in ("x", "xd", "xdd", "u_ext"):
            rms = np.array([r["null"][m][k]["rms"] for r in by[c]]).mean(0) * units[k][1]
            sig = np.array([r["null"]["signal_rms"][k] for r in by[c]]).mean(0) * units[k][1]
            cells.append(f"{rms[0]:.3g}/{rms[1]:.3g} [{100*rms[0]/sig[0]:.1f}/{100*rms[1]/sig[1]:.1f} %]")
        z = np.array([np.array(r["null"][m]["x"]["bias"]) / np.array(r["null"][m]["x"]["bias_se"]) for r in by[c]])
        cells.append(", ".join(f"{a:+.1f}/{b:+.1f}" for a, b in z))
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
print("\n".join(lines))
