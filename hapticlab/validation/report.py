"""Figures 7-9, Tables 1-2 beside the paper's, and the markdown report of a study."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from hapticlab.analysis.choices import ISOLATION_METHODS, method_info
from hapticlab.validation import paper_values as paper
from hapticlab.validation.configurations import CONFIGURATIONS, TABLE_VARIABLE
from hapticlab.validation.tables import (
    PARAMETERS,
    SIGNALS,
    StudySummary,
    fmt,
    ordered_configs,
)

SIGNAL_LABEL = {"x": "Δx", "xd": "Δẋ", "xdd": "Δẍ", "u_ext": "Δu_ext"}


def method_label(method: str) -> str:
    """A method's name in tables and figures (its registered ``label``)."""
    return method_info(method).label


def paper_methods() -> list[str]:
    """The paper's methods (FJI and its baselines), in registry order."""
    return [m for m in ISOLATION_METHODS.names() if method_info(m).origin in ("paper", "baseline")]


def new_methods() -> list[str]:
    """hapticlab's isolation methods, each compared with min(FJI, GOM) row by row.

    Newest first: each built-in one builds on the one registered before it
    (rFJI, aFJI, mFJI), so the report leads with the most developed.
    """
    names = ISOLATION_METHODS.names()
    return [m for m in reversed(names) if method_info(m).origin == "hapticlab"]


def part_methods(part: str) -> list[str]:
    """Methods of Table 1 ``part``: the paper's that it reports there, then hapticlab's."""
    reported = [
        m
        for m in paper_methods()
        if any(CONFIGURATIONS[c].table == part for c in paper.TABLE_1.get(m, {}))
    ]
    return reported + new_methods()


NEW_METHOD_NOTE = {
    "mfji": "mFJI is aFJI with the high-pass distortion of the estimated model's response "
    "removed, iterated with the estimate (docs/residual-jerk-isolation.md); it changes "
    "the feedback FJI's high-pass loses, not what it lets through of the movement.",
    "afji": "aFJI is FJI on every axis where the session's null trials show no leakage of "
    "the movement through FJI's high-pass (|mean Δx error| ≤ 4 SE), and rFJI where they do "
    "(docs/residual-jerk-isolation.md); where nothing leaks it equals FJI.",
    "rfji": "rFJI subtracts the mean unperturbed jerk on both axes of every session.",
}
TARGET_SIGNALS = ("x", "u_ext")
"""Signals of the new methods' target: no worse than min(FJI, GOM) on Δx and Δu_ext."""
DPI = 110
COLORS = {"fji": "tab:blue", "gom": "tab:orange", "rfji": "tab:green", "afji": "tab:purple"}
"""Colours of the methods in Figure 9; the others take the next of :data:`MORE_COLORS`."""
MORE_COLORS = ("tab:red", "tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:gray")

# Why a row may differ from the paper, by method and direction (ours higher or lower).
REASONS = {
    ("fji", "higher"): (
        "FJI's error is what the high-pass removes of the feedback response below its "
        "cut-off plus what it keeps of the unperturbed movement above it; both depend on "
        "the arm's feedback dynamics, which in our arm (published muscle parameters, "
        "calibrated co-activation, no recorded trajectories) are not the authors'."
    ),
    ("fji", "lower"): (
        "our unperturbed movements are one smooth minimum-jerk profile plus noise (the "
        "authors drove theirs with recorded human trajectories, which carry more "
        "high-frequency movement energy), so less of the movement leaks through the filter."
    ),
    ("gom", "higher"): (
        "GOM's error grows with trial-to-trial variability at onset, i.e. with our "
        "noise calibration; our noise gives more variability than the authors'."
    ),
    ("gom", "lower"): (
        "GOM's error grows with trial-to-trial variability at onset, i.e. with our "
        "noise calibration; our noise gives less variability than the authors'."
    ),
    ("erd", "higher"): (
        "ERD holds the state at onset constant; its error is the unperturbed movement "
        "itself within 115 ms, so it scales with the hand's speed at the trigger."
    ),
    ("erd", "lower"): (
        "ERD holds the state at onset constant; its error is the unperturbed movement "
        "itself within 115 ms, so it scales with the hand's speed at the trigger."
    ),
}


def _save(fig: Figure, path: Path) -> str:
    fig.savefig(path, dpi=DPI)
    return path.name


def figure_7(summary: StudySummary) -> Figure:
    """Mean ESDs of unperturbed and perturbed jerks with the mean cut-offs (Figure 7)."""
    fig = Figure(figsize=(10, 4), layout="constrained")
    axes = fig.subplots(1, 2, sharey=True)
    esd = summary.esd
    for a, ax in enumerate(axes):
        ax.semilogy(esd["freqs"], esd["psi_up"][:, a], color="tab:green", label="ψ_UP")
        # psi_P wide and translucent under the thin dashed psi_FB, so both stay visible
        ax.semilogy(
            esd["freqs"],
            esd["psi_p"][:, a],
            color="tab:red",
            linewidth=4.0,
            alpha=0.45,
            label="ψ_P",
        )
        fb = esd["psi_p"][:, a] - esd["psi_up"][:, a]
        ax.semilogy(
            esd["freqs"], np.where(fb > 0, fb, np.nan), "--", color="tab:purple", label="ψ_FB"
        )
        fc, sd = summary.cutoff_hz[0, a], summary.cutoff_hz[1, a]
        ax.axvline(fc, color="k", linestyle=":", label=f"f_c,HP,{a + 1} = {fc:.2f} ({sd:.2f}) Hz")
        pf, ps = paper.CUTOFF_HZ[a]
        ax.axvline(pf, color="0.5", linestyle="-.", label=f"paper {pf:.2f} ({ps:.2f}) Hz")
        ax.set_xlabel("frequency (Hz)")
        ax.set_title(f"axis x{a + 1}")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="small")
    axes[0].set_ylabel("ESD of jerk ((m/s³)² s²)")
    fig.suptitle(f"Figure 7: mean ESDs over {summary.runs.get('original', 0)} simulations")
    return fig


def figure_8(summary: StudySummary) -> Figure:
    """NRMSE of the variational dynamics against time after onset (Figure 8)."""
    fig = Figure(figsize=(7, 4.2), layout="constrained")
    ax = fig.subplots()
    colors = dict(zip(SIGNALS, ("tab:blue", "tab:orange", "tab:green", "tab:red"), strict=True))
    for method, style in (("fji", "-"), ("gom", "--")):
        for s in SIGNALS:
            t, v = summary.nrmse_tp[method][s]
            ax.plot(t, v, style, color=colors[s], label=f"{method_label(method)} {SIGNAL_LABEL[s]}")
    ax.set_xlabel("t_p (ms)")
    ax.set_ylabel("NRMSE (%)")
    ax.set_yscale("log")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small", ncol=2)
    ax.set_title("Figure 8: NRMSE of the estimated variational dynamics (original)")
    return fig


def figure_9(summary: StudySummary) -> Figure:
    """NRMSE per configuration for FJI and GOM, ours and the paper's (Figure 9).

    As the paper's Figure 9, one panel per varied quantity (Tables 1B-D: T_mov,
    f_c,N, alpha_N), the original configuration in each. The paper's values
    are drawn at every configuration of its tables (its intermediate values
    are not published); ours at the configurations this study ran, so a study
    of the original configuration alone shows its point against the paper's
    curves.
    """
    fig = Figure(figsize=(13, 4.8), layout="constrained")
    axes = fig.subplots(1, 3, sharey=True)
    shown = {m for p in ("B", "C", "D") for m in part_methods(p)}
    figure_methods = [m for m in paper_methods() if m in shown]
    figure_methods += [m for m in ISOLATION_METHODS.names() if m in shown - set(figure_methods)]
    more = iter(MORE_COLORS * len(figure_methods))
    colors = {m: COLORS.get(m) or next(more) for m in figure_methods}
    for ax, part in zip(axes, ("B", "C", "D"), strict=True):
        attr, label = TABLE_VARIABLE[part]
        every = [c.name for c in CONFIGURATIONS.values() if c.table in ("A", part)]
        every.sort(key=lambda n: getattr(CONFIGURATIONS[n], attr))
        names = [n for n in every if n in summary.runs]
        xs_all = [getattr(CONFIGURATIONS[n], attr) for n in every]
        for method in figure_methods:
            color = colors[method]
            if method not in summary.table1:
                continue
            for s, marker in (("x", "o"), ("u_ext", "s")):
                have = [n for n in names if n in summary.table1[method]]
                ours = [summary.table1[method][n][s][0] for n in have]
                ax.plot(
                    [getattr(CONFIGURATIONS[n], attr) for n in have],
                    ours,
                    marker=marker,
                    color=color,
                    label=f"{method_label(method)} {SIGNAL_LABEL[s]}",
                )
                if method not in paper.TABLE_1:
                    continue
                ref = [paper.TABLE_1[method][n][s][0] for n in every]
                ax.plot(
                    xs_all,
                    ref,
                    marker=marker,
                    color=color,
                    linestyle=":",
                    alpha=0.6,
                    label=f"paper {method_label(method)} {SIGNAL_LABEL[s]}",
                )
        ax.set_xlabel(label)
        ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
        ax.set_title(f"Table 1{part}")
    axes[0].set_ylabel("NRMSE (%)")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=6, fontsize="x-small")
    ran = ", ".join(summary.runs)
    fig.suptitle(
        f"Figure 9: NRMSE by configuration (solid: ours, configurations run: {ran}; dotted: paper)"
    )
    return fig


def _ratio_words(ours: float, ref: float) -> str:
    return f"{ours / ref:.2g}× the paper's" if ref > 0 else "paper value 0"


def table_1_part(summary: StudySummary, part: str) -> list[str]:
    """Markdown of one part of Table 1 with the paper's values beside ours."""
    names = [
        c.name
        for c in CONFIGURATIONS.values()
        if (c.table == part or (part != "A" and c.table == "A")) and c.name in summary.runs
    ]
    methods = part_methods(part)
    head = (
        "| method | configuration | "
        + " | ".join(f"{SIGNAL_LABEL[s]} ours | {SIGNAL_LABEL[s]} paper" for s in SIGNALS)
        + " |"
    )
    lines = [head, "|" + "---|" * (2 + 2 * len(SIGNALS))]
    verdicts = []
    for method in methods:
        if method not in summary.table1:
            continue
        for n in names:
            ours = summary.table1[method].get(n)
            ref = paper.TABLE_1.get(method, {}).get(n)
            if ours is None:
                continue
            cells = []
            for s in SIGNALS:
                cells += [fmt(ours[s]), fmt(ref[s]) if ref else "-"]
            lines.append(f"| {method_label(method)} | {n} | " + " | ".join(cells) + " |")
            if ref:
                verdicts.append(_row_verdict(method, n, ours, ref))
    return lines + [""] + verdicts


def _row_verdict(method: str, config: str, ours: dict, ref: dict) -> str:
    ratios = {s: ours[s][0] / ref[s][0] for s in SIGNALS if ref[s][0] > 0}
    within = [s for s, r in ratios.items() if 0.5 <= r <= 2.0]
    head = f"- **{method_label(method)}, {config}**: "
    if len(within) == len(ratios):
        return (
            head
            + "agrees with the paper within a factor of 2 on all four signals ("
            + ", ".join(f"{SIGNAL_LABEL[s]} {_ratio_words(ours[s][0], ref[s][0])}" for s in SIGNALS)
            + ")."
        )
    off = [s for s in ratios if s not in within]
    direction = "higher" if np.exp(np.mean(np.log([ratios[s] for s in off]))) > 1 else "lower"
    return (
        head
        + "differs on "
        + ", ".join(f"{SIGNAL_LABEL[s]} ({_ratio_words(ours[s][0], ref[s][0])})" for s in off)
        + f"; ours is {direction}. Why: "
        + REASONS[(method, direction)]
    )


def _best(summary: StudySummary, config: str, signal: str) -> str | None:
    vals = {
        m: summary.table1[m][config][signal][0]
        for m in ("fji", "gom")
        if config in summary.table1.get(m, {})
    }
    return min(vals, key=vals.get) if len(vals) == 2 else None


def paper_claims(summary: StudySummary) -> list[str]:
    """The paper's qualitative statements about Tables 1-2, checked on our numbers."""
    out = []

    def check(text: str, holds: bool | None, detail: str) -> None:
        if holds is None:
            return
        out.append(f"- {'holds' if holds else '**does not hold**'}: {text} ({detail})")

    def fmt_pair(cfg, s):
        return (
            f"FJI {summary.table1['fji'][cfg][s][0]:.2f} %, "
            f"GOM {summary.table1['gom'][cfg][s][0]:.2f} %"
        )

    t1 = summary.table1
    if "original" in t1.get("fji", {}) and "original" in t1.get("gom", {}):
        holds = all(_best(summary, "original", s) == "fji" for s in SIGNALS)
        check(
            "in the original configuration FJI beats GOM on every signal",
            holds,
            "; ".join(f"{SIGNAL_LABEL[s]}: {fmt_pair('original', s)}" for s in SIGNALS),
        )
        if "erd" in t1 and "original" in t1["erd"]:
            holds = all(t1["erd"]["original"][s][0] > t1["gom"]["original"][s][0] for s in SIGNALS)
            check(
                "ERD is the worst method on every signal",
                holds,
                f"ERD Δx {t1['erd']['original']['x'][0]:.0f} %",
            )
    for cfg, text in (
        ("tmov1", "for T_mov = 1 s"),
        ("fcn1", "for f_c,N = 1 Hz"),
        ("alpha5", "for α_N = 5"),
    ):
        if cfg in t1.get("fji", {}):
            others = [s for s in SIGNALS if s != "x"]
            holds = all(_best(summary, cfg, s) == "gom" for s in others)
            check(
                f"{text} GOM beats FJI on all signals but Δx",
                holds,
                "; ".join(f"{SIGNAL_LABEL[s]}: {fmt_pair(cfg, s)}" for s in SIGNALS),
            )
    for cfg, text in (
        ("tmov3", "for T_mov = 3 s"),
        ("fcn3", "for f_c,N = 3 Hz"),
        ("alpha20", "for α_N = 20"),
    ):
        if cfg in t1.get("fji", {}):
            holds = all(_best(summary, cfg, s) == "fji" for s in SIGNALS)
            check(
                f"{text} FJI beats GOM on every signal",
                holds,
                "; ".join(f"{SIGNAL_LABEL[s]}: {fmt_pair(cfg, s)}" for s in SIGNALS),
            )
    if "tmov1" in t1.get("fji", {}) and "original" in t1.get("fji", {}):
        holds = t1["fji"]["tmov1"]["x"][0] > t1["fji"]["original"]["x"][0]
        check(
            "faster movements (T_mov = 1 s) make FJI worse",
            holds,
            f"Δx {t1['fji']['tmov1']['x'][0]:.2f} % vs {t1['fji']['original']['x'][0]:.2f} %",
        )
    t2 = summary.table2a
    if "fji" in t2 and "gom" in t2:
        k_f = np.mean([t2["fji"][p][0] for p in PARAMETERS if p.startswith("K")])
        k_g = np.mean([t2["gom"][p][0] for p in PARAMETERS if p.startswith("K")])
        check(
            "FJI's stiffness NAE is lower than GOM's (Table 2A)",
            k_f < k_g,
            f"mean over elements FJI {k_f:.1f} %, GOM {k_g:.1f} %; paper 7.2 % vs 14.2 %",
        )
    t2b = summary.table2b
    if "fji" in t2b and "gom" in t2b:
        check(
            "FJI's simulated-back RSS is lower than GOM's (Table 2B)",
            t2b["fji"]["rss"][0] < t2b["gom"]["rss"][0],
            f"FJI {t2b['fji']['rss'][0]:.2f}, GOM {t2b['gom']['rss'][0]:.2f} N² m²; "
            "paper 8.10 vs 17.31",
        )
    return out


def table_2(summary: StudySummary) -> list[str]:
    new = [m for m in new_methods() if m in summary.table2a]
    extra = "".join(f" {method_label(m)} ours |" for m in new)
    head = "| parameter | FJI ours | FJI paper | GOM ours | GOM paper |" + extra
    lines = [head, "|---|---|---|---|---|" + "---|" * len(new)]
    for p in PARAMETERS:
        row = [p]
        for m in ("fji", "gom"):
            ours = summary.table2a.get(m, {}).get(p)
            ref = paper.TABLE_2A[m][p]
            row += [fmt(ours) if ours else "-", fmt(ref)]
        for m in new:
            ours = summary.table2a[m].get(p)
            row.append(fmt(ours) if ours else "-")
        lines.append("| " + " | ".join(row) + " |")
    lines += [
        "",
        "| criterion | FJI ours | FJI paper | GOM ours | GOM paper |" + extra,
        "|---|---|---|---|---|" + "---|" * len(new),
    ]
    for k, label, digits in (("rss", "RSS (N² m²)", 2), ("aic", "AIC", 0), ("bic", "BIC", 0)):
        row = [label]
        for m in ("fji", "gom"):
            ours = summary.table2b.get(m, {}).get(k)
            row += [fmt(ours, digits) if ours else "-", fmt(paper.TABLE_2B[m][k], digits)]
        for m in new:
            ours = summary.table2b.get(m, {}).get(k)
            row.append(fmt(ours, digits) if ours else "-")
        lines.append("| " + " | ".join(row) + " |")
    return lines


def _paired(a: list[float], b: list[float]) -> tuple[float, float]:
    """Mean and standard error of the paired differences ``a - b`` over runs."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    se = float(d.std(ddof=1) / np.sqrt(d.size)) if d.size > 1 else float("nan")
    return float(d.mean()), se


def _paired_text(d: float, se: float, digits: int = 2) -> str:
    """``+d (SE)``, or ``+d (SE n/a: one run)`` where a single run leaves the SE undefined."""
    if not np.isfinite(se):
        return f"{d:+.{digits}f} (SE n/a: one run)"
    return f"{d:+.{digits}f} ({se:.{digits}f})"


def method_comparison(summary: StudySummary, new: str = "afji") -> tuple[list[str], dict]:
    """The new methods' target, row by row: ``new`` against min(FJI, GOM) on Δx and Δu_ext.

    A row meets the target when the new method's mean NRMSE over runs is no
    larger than the smaller of FJI's and GOM's on both signals. The paired
    difference over runs (same simulated data) and its standard error say
    whether a miss is beyond the runs' noise. Table 2's criterion: the new
    method's mean K NAE (K11, K12, K22) below FJI's in the original
    configuration.

    Returns the markdown lines and a JSON-ready verdict per row.
    """
    t1, runs = summary.table1, summary.table1_runs
    if new not in t1 or "fji" not in t1 or "gom" not in t1:
        return [], {}
    head = "| configuration | " + " | ".join(
        f"{SIGNAL_LABEL[s]} FJI | {SIGNAL_LABEL[s]} GOM | {SIGNAL_LABEL[s]} {method_label(new)} "
        f"| new − best (paired SE)"
        for s in TARGET_SIGNALS
    )
    lines = [head + " | target |", "|---|" + "---|" * (4 * len(TARGET_SIGNALS) + 1)]
    verdict: dict = {}
    misses = []
    for cfg in ordered_configs(summary):
        if cfg not in t1[new]:
            continue
        cells, ok = [], True
        row: dict = {}
        for s in TARGET_SIGNALS:
            f, g, n = (t1[m][cfg][s][0] for m in ("fji", "gom", new))
            best = "fji" if f <= g else "gom"
            d, se = _paired(runs[new][cfg][s], runs[best][cfg][s])
            met = n <= min(f, g)
            ok &= met
            cells += [f"{f:.2f}", f"{g:.2f}", f"**{n:.2f}**" if met else f"{n:.2f}"]
            cells.append(f"{_paired_text(d, se)} vs {method_label(best)}")
            row[s] = {"new": n, "fji": f, "gom": g, "best": best, "diff": d, "diff_se": se}
            if not met:
                if np.isfinite(se):
                    beyond = "within" if abs(d) <= 2 * se else "beyond"
                    paired = f"paired difference {d:+.2f} ± {se:.2f} pp; {beyond} 2 SE"
                else:
                    paired = f"paired difference {d:+.2f} pp; SE n/a: one run"
                misses.append(
                    f"{cfg} {SIGNAL_LABEL[s]}: {method_label(new)} {n:.2f} % against "
                    f"{method_label(best)} {min(f, g):.2f} % ({paired})"
                )
        row["met"] = ok
        verdict[cfg] = row
        lines.append(f"| {cfg} | " + " | ".join(cells) + f" | {'met' if ok else '**missed**'} |")
    n_met = sum(v["met"] for v in verdict.values())
    lines += ["", f"Target met in {n_met} of {len(verdict)} rows."]
    if misses:
        lines += ["", "Where the target is missed:", ""] + [f"- {m}" for m in misses]
    k_runs = summary.k_nae_runs
    if "original" in k_runs.get(new, {}) and "original" in k_runs.get("fji", {}):
        kn, kf = (float(np.mean(k_runs[m]["original"])) for m in (new, "fji"))
        d, se = _paired(k_runs[new]["original"], k_runs["fji"]["original"])
        met = kn < kf
        verdict["table2_K"] = {"new": kn, "fji": kf, "diff": d, "diff_se": se, "met": met}
        paired = f"{d:+.1f} ± {se:.1f} pp" if np.isfinite(se) else f"{d:+.1f} pp, SE n/a: one run"
        lines += [
            "",
            f"Table 2 (original): mean K NAE (K11, K12, K22) {method_label(new)} {kn:.1f} % "
            f"against FJI {kf:.1f} % (paired difference {paired}): "
            + ("target met." if met else "**target missed**."),
        ]
    return lines, verdict


def null_table(summary: StudySummary) -> list[str]:
    """Each method's error on null trials (true Δ = 0), per configuration."""
    if not summary.null:
        return []
    lines = [
        "| configuration | method | Δx RMS µm (x1, x2) | Δu_ext RMS N (x1, x2) | "
        "mean |bias|/SE Δx, Δu_ext |",
        "|---|---|---|---|---|",
    ]
    for cfg in ordered_configs(summary):
        for m in ISOLATION_METHODS.names():
            e = summary.null.get(m, {}).get(cfg)
            if e is None:
                continue
            x = ", ".join(f"{v * 1e6:.1f}" for v in e["x"]["rms"])
            u = ", ".join(f"{v:.3f}" for v in e["u_ext"]["rms"])
            z = f"{np.mean(e['x']['bias_z']):.2f}, {np.mean(e['u_ext']['bias_z']):.2f}"
            lines.append(f"| {cfg} | {method_label(m)} | {x} | {u} | {z} |")
    return lines


def coverage_lines(summary: StudySummary) -> list[str]:
    """Measured coverage of the bootstrap intervals of π, D, K over all runs."""
    if not summary.coverage:
        return []
    lines = [
        "| method | π | D | K |",
        "|---|---|---|---|",
    ]
    for m in ISOLATION_METHODS.names():
        cov = summary.coverage.get(m)
        if not cov:
            continue
        cells = []
        for g in ("pi", "D", "K"):
            c = cov.get(g)
            cells.append(f"{c[0]}/{c[1]} ({100 * c[0] / c[1]:.0f} %)" if c and c[1] else "-")
        lines.append(f"| {method_label(m)} | " + " | ".join(cells) + " |")
    return lines


def write_study_report(summary: StudySummary, out_dir: str | Path) -> Path:
    """Figures, tables (JSON and markdown) and ``report.md`` in ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figures = []
    if summary.esd is not None:
        figures.append(_save(figure_7(summary), out / "figure7_esd.png"))
    if summary.nrmse_tp and "gom" in summary.nrmse_tp:
        figures.append(_save(figure_8(summary), out / "figure8_nrmse_tp.png"))
    if "gom" in summary.table1 and "fji" in summary.table1:
        figures.append(_save(figure_9(summary), out / "figure9_configurations.png"))
    runs = ", ".join(f"{c}: {n}" for c, n in summary.runs.items())
    lines = [
        "# Validation study: reproduction of Tables 1-2 (Börner, Endo & Hirche 2020)",
        "",
        f"Arm model: **{summary.arm}**. Runs per configuration: {runs}. Every run is one "
        "simulation-design session (100 static trials; 60 perturbed reaches, each with its "
        "unperturbed twin); FJI, GOM, ERD and hapticlab's rFJI (residual FJI) and aFJI "
        "(adaptive FJI; docs/residual-jerk-isolation.md) are applied to the same data with "
        "T_est = 115 ms. Values are cross-simulation mean (SD): the mean of the "
        "within-simulation means and the mean of the within-simulation SDs (section 3).",
        "",
    ]
    if summary.cutoff_hz is not None:
        c = summary.cutoff_hz
        lines += [
            f"FJI cut-offs: [{c[0, 0]:.2f} ({c[1, 0]:.2f}), {c[0, 1]:.2f} ({c[1, 1]:.2f})] "
            "Hz between simulations; paper [1.89 (0.08), 2.24 (0.04)] Hz.",
            "",
        ]
    lines += ["## What the paper claims, checked on our numbers", ""] + paper_claims(summary)
    for part, title in (
        ("A", "original configuration"),
        ("B", "movement duration T_mov"),
        ("C", "noise cut-off f_c,N"),
        ("D", "noise amplitude α_N"),
    ):
        if part == "A" or any(CONFIGURATIONS[c].table == part for c in summary.runs):
            lines += [
                "",
                f"## Table 1{part}: NRMSE (%) of the variational dynamics, {title}",
                "",
            ] + table_1_part(summary, part)
    if summary.table2a:
        lines += [
            "",
            "## Table 2: NAE (%) of π, D, K and the estimated model simulated back",
            "",
            "Original configuration. π has no SD in the paper (one static "
            "estimate per simulation); ours gives the SD over simulations.",
            "",
        ]
        lines += table_2(summary)
    verdict = {}
    for new in new_methods():
        comparison, verdict[new] = method_comparison(summary, new)
        if comparison:
            lines += [
                "",
                f"## {method_label(new)} against min(FJI, GOM), row by row",
                "",
                "NRMSE (%) mean over runs; bold where the new method is no worse than the "
                "better of FJI and GOM. The paired difference is over runs on the same "
                "simulated data. " + NEW_METHOD_NOTE.get(new, ""),
                "",
            ] + comparison
    nulls = null_table(summary)
    if nulls:
        lines += [
            "",
            "## Isolation error on null trials",
            "",
            "Each session's unperturbed reaches with a pseudo-onset at their trigger crossing "
            "(true Δ = 0), the perturbed trials' cut-offs; RMS over trials and the 115 ms "
            "interval, mean over runs. A lower bound for FJI and rFJI (null trials cannot "
            "show how the high-pass distorts a real feedback response).",
            "",
        ] + nulls
    cover = coverage_lines(summary)
    if cover:
        lines += [
            "",
            "## Coverage of the bootstrap intervals",
            "",
            "Share of the 95 % bootstrap intervals (over trials, isolation held fixed) that "
            "contain the simulated truth, over all runs and configurations and the elements "
            "π1-3, D11, D12, D21, D22, K11, K12, K22. The interval covers sampling "
            "variation only: an estimator's bias (FJI's and GOM's on K) lowers coverage. "
            "The twin row isolates with the simulated unperturbed twin itself, so what is "
            "left is sampling variation and the arm's departure from the impedance model.",
            "",
        ] + cover
    peak = ", ".join(f"{c} {v[0]:.3f} ({v[1]:.3f})" for c, v in summary.peak_velocity.items())
    lines += [
        "",
        f"Peak hand speed of the unperturbed reaches (m/s): {peak} "
        "(paper: T_mov 1/2/3 s → 0.748/0.378/0.254).",
        "",
    ]
    if figures:
        lines += ["## Figures", ""] + [f"![{f}]({f})" for f in figures]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    (out / "tables.json").write_text(
        json.dumps(
            {
                "runs": summary.runs,
                "table1": summary.table1,
                "table2a": summary.table2a,
                "table2b": summary.table2b,
                "arm": summary.arm,
                "cutoff_hz": None if summary.cutoff_hz is None else summary.cutoff_hz.tolist(),
                "comparison": verdict,
                "null": summary.null,
                "coverage": summary.coverage,
            },
            indent=1,
        )
    )
    return path


def format_table_1a(summary: StudySummary) -> str:
    """Plain-text Table 1A for the terminal."""
    lines = [
        f"{'method':8}" + "".join(f"{SIGNAL_LABEL[s] + ' ours':>18}{'paper':>16}" for s in SIGNALS)
    ]
    for m in paper_methods():
        ours = summary.table1.get(m, {}).get("original")
        ref = paper.TABLE_1.get(m, {}).get("original")
        if ours is None or ref is None:
            continue
        lines.append(
            f"{method_label(m):8}"
            + "".join(f"{fmt(ours[s]):>18}{fmt(ref[s]):>16}" for s in SIGNALS)
        )
    return "\n".join(lines)
