"""Report of one analysis: figures (PNG) and a markdown/JSON summary.

:func:`write_report` writes into one directory

- ``esd.png``: averaged jerk ESDs and FJI cut-offs per axis (paper Figure 7B),
  only when the isolation computed spectra;
- ``variational.png``: estimated (and, with twins, true) variational signals
  over the estimation interval;
- ``ellipses.png``: endpoint inertia, damping and stiffness ellipses at the
  onset posture (Figure 11), with those of bootstrap replicates behind them;
- ``t_est_sweep.png``: estimates against the estimation interval (Figure 12);
- ``summary.md`` and ``summary.json``.

Variational quantities follow the paper's sign, ``Delta = unperturbed -
measured``. Figures are drawn with the Agg backend and closed after saving.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from hapticlab.analysis.bootstrap import (
    DEFAULT_LEVEL,
    DEFAULT_SEED,
    ISOLATION_NOTES,
    BootstrapIntervals,
    endpoint_replicates,
)
from hapticlab.analysis.choices import DEFAULT_BOOTSTRAP_ISOLATION, default_n_boot
from hapticlab.analysis.isolation import twin_reference
from hapticlab.analysis.pipeline import AnalysisResult, samples
from hapticlab.analysis.reisolation import session_intervals
from hapticlab.analysis.spectra import JerkSpectra
from hapticlab.analysis.summary import (
    IntervalSweep,
    bootstrap_note,
    ellipse,
    endpoint_impedance_at_onset,
    json_safe,
    result_summary,
    t_est_sweep,
)
from hapticlab.model.kinematics import endpoint_impedance
from hapticlab.model.rigid_body import inertia_matrix

AXIS_COLORS = ("tab:blue", "tab:orange")
"""Colour of the x1 and x2 axis in every figure."""
TRUE_COLORS = ("navy", "saddlebrown")
"""Darker shades of :data:`AXIS_COLORS` for true signals."""
TRUE_STYLE = (0, (4, 3))
ESD_MAX_HZ = 20.0
REPLICATES_SHOWN = 50
"""Bootstrap replicates whose ellipses are drawn behind the estimate."""
DPI = 120

_VARIATIONAL = (
    # key, plot label, text label, unit, scale from SI
    ("x", r"$\Delta x$", "Δx", "mm", 1e3),
    ("xd", r"$\Delta \dot{x}$", "Δẋ", "mm/s", 1e3),
    ("xdd", r"$\Delta \ddot{x}$", "Δẍ", "m/s²", 1.0),
    ("u_ext", r"$\Delta u_{ext}$", "Δu_ext", "N", 1.0),
)
_D_ELEMENTS = ((0, 0), (0, 1), (1, 0), (1, 1))
_K_ELEMENTS = ((0, 0), (0, 1), (1, 1))  # symmetric


# ----------------------------------------------------------------------------- helpers


def _style(ax, xlabel: str, ylabel: str, title: str = "") -> None:
    """Labels, title and a light grid."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title, fontsize="medium")
    ax.grid(True, alpha=0.3)


def _vline(ax, x: float, label: str, color: str = "k", style: str = "-") -> None:
    ax.axvline(x, color=color, linestyle=style, linewidth=1.0, label=label)


def _save(fig: Figure, path: Path) -> Path:
    fig.savefig(path, dpi=DPI)
    return path


def _fmt(value, fmt: str) -> str:
    """Format a number, '–' for None or non-finite."""
    if value is None or not math.isfinite(float(value)):
        return "–"
    return format(float(value), fmt)


def _coord(value: float, decimals: int = 3) -> str:
    """A coordinate rounded for a title: no "-0.000" for a value that rounds to zero."""
    r = round(float(value), decimals) + 0.0  # + 0.0 turns -0.0 into 0.0
    return f"{r:.{decimals}f}"


def _spread(value, fmt: str) -> str:
    """A spread (SD, SE); "n/a" where it is zero or undefined (one window, one trial)."""
    if value is None or not math.isfinite(float(value)) or float(value) <= 0.0:
        return "n/a"
    return format(float(value), fmt)


def _has_spectra(spectra: JerkSpectra | None) -> bool:
    return spectra is not None and spectra.freqs.size > 0


def _estimation_interval(result: AnalysisResult) -> tuple[slice, np.ndarray]:
    """Window samples of the dynamic estimation interval and their time after onset in ms."""
    ct = result.dynamic.conditioned
    n = samples(result.config.T_est_dynamic, result.session.sample_rate_hz)
    return slice(ct.lead, ct.lead + n), np.arange(n) * ct.dt * 1e3


# ----------------------------------------------------------------------------- figures


def figure_esd(spectra: JerkSpectra) -> Figure:
    """Averaged jerk ESDs psi_UP, psi_P, psi_FB per axis and the cut-offs (Figure 7B).

    psi_FB = psi_P - psi_UP is drawn where it is positive (log axis).
    """
    fig = Figure(figsize=(10, 4), layout="constrained")
    axes = fig.subplots(1, 2, sharey=True)
    band = spectra.freqs <= ESD_MAX_HZ
    f = spectra.freqs[band]
    # psi_P as a wide translucent band under the thin dashed psi_FB: where the two coincide
    # (above the cut-off psi_UP is negligible) both stay visible
    curves = (
        (r"$\psi_{UP}$", spectra.psi_up, "tab:green", "-", 1.5, 1.0),
        (r"$\psi_{P}$", spectra.psi_p, "tab:red", "-", 4.0, 0.45),
        (r"$\psi_{FB} = \psi_P - \psi_{UP}$", spectra.psi_fb, "tab:purple", "--", 1.3, 1.0),
    )
    top = max(float(np.max(c[1][band])) for c in curves)
    measured = np.concatenate([spectra.psi_up[band].ravel(), spectra.psi_p[band].ravel()])
    measured = measured[measured > 0.0]
    bottom = max(float(measured.min()) if measured.size else 0.0, top * 1e-9) / 3.0
    for a, ax in enumerate(axes):
        for label, psi, color, style, width, alpha in curves:
            y = psi[band, a]
            ax.plot(
                f,
                np.where(y > 0.0, y, np.nan),
                color=color,
                linestyle=style,
                linewidth=width,
                alpha=alpha,
                label=label,
            )
        fc = float(spectra.cutoff_hz[a])
        how = " (fallback)" if spectra.fallback[a] else ""
        _vline(ax, fc, rf"$f_{{c,HP,{a + 1}}}$ = {fc:.2f} Hz{how}", style=":")
        ax.set_yscale("log")
        ax.set_xlim(0.0, ESD_MAX_HZ)
        ax.set_xticks(np.arange(0.0, ESD_MAX_HZ + 1.0, 5.0))
        ax.set_ylim(bottom, top * 3.0)
        _style(
            ax, "frequency (Hz)", "ESD of jerk ((m/s³)² s²)" if a == 0 else "", f"axis $x_{a + 1}$"
        )
        ax.legend(fontsize="small")
    fig.suptitle("Averaged energy spectral densities of the jerks")
    return fig


def figure_variational(result: AnalysisResult, summary: dict | None = None) -> Figure:
    """Estimated variational signals of all perturbed trials over the estimation interval.

    Thin translucent lines, one colour per axis; with twins the true
    variational signals dashed and the NRMSE (mean (SD) over trials, both
    axes) in the panel titles.
    """
    summary = result_summary(result) if summary is None else summary
    ct = result.dynamic.conditioned
    sl, t_ms = _estimation_interval(result)
    meas = ct.window[:, sl]
    est = result.dynamic.isolation.unperturbed[:, sl]
    true = twin_reference(ct).unperturbed[:, sl] if ct.twin_window is not None else None
    nrmse = summary.get("nrmse")
    fig = Figure(figsize=(11, 7), layout="constrained")
    axes = fig.subplots(2, 2, sharex=True)
    for k, (ax, (key, label, _, unit, scale)) in enumerate(
        zip(axes.flat, _VARIATIONAL, strict=True)
    ):
        d_est = (getattr(est, key) - getattr(meas, key)) * scale
        for a, color in enumerate(AXIS_COLORS):
            ax.plot(t_ms, d_est[:, :, a].T, color=color, linewidth=0.7, alpha=0.35)
        if true is not None:
            d_true = (getattr(true, key) - getattr(meas, key)) * scale
            for a, color in enumerate(TRUE_COLORS):
                ax.plot(
                    t_ms,
                    d_true[:, :, a].T,
                    color=color,
                    linewidth=0.7,
                    alpha=0.6,
                    linestyle=TRUE_STYLE,
                )
        title = label
        if nrmse is not None:
            m, s = nrmse[key]
            title += f"   NRMSE {_fmt(m, '.2f')} ({_fmt(s, '.2f')}) %"
        ax.axhline(0.0, color="k", linewidth=0.5)
        _style(ax, "time after onset (ms)" if k >= 2 else "", f"{label} ({unit})", title)
    handles = [
        Line2D([], [], color=c, label=f"$x_{a + 1}$ estimated") for a, c in enumerate(AXIS_COLORS)
    ]
    if true is not None:
        handles += [
            Line2D([], [], color=c, linestyle=TRUE_STYLE, label=f"$x_{a + 1}$ true (twin)")
            for a, c in enumerate(TRUE_COLORS)
        ]
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles))
    fig.suptitle(
        f"Variational dynamics Δ = unperturbed − measured, method {result.config.method}, "
        f"{ct.n_perturbed} perturbed trials"
    )
    return fig


def figure_ellipses(
    result: AnalysisResult,
    summary: dict | None = None,
    bootstrap: BootstrapIntervals | None = None,
    n_shown: int = REPLICATES_SHOWN,
) -> Figure:
    """Endpoint inertia, damping and stiffness ellipses at the onset posture (Figure 11).

    The ellipse of a 2x2 matrix A is ``{A_sym u : |u| = 1}`` (symmetric
    part), drawn in the matrix's units along the shoulder-frame axes; the
    true ellipse dashed when the session has truth. With a bootstrap, the
    ellipses of its first ``n_shown`` replicates (M_x from the replicate's pi,
    D_x and K_x from its means over windows, at the same posture) are drawn
    thin and translucent behind the estimate: their scatter is the sampling
    uncertainty over trials (the isolation held fixed).
    """
    summary = result_summary(result) if summary is None else summary
    ep = endpoint_impedance_at_onset(result)
    replicates: list[np.ndarray | None] = [None, None, None]
    if bootstrap is not None and n_shown > 0:
        er = endpoint_replicates(bootstrap, ep.q, result.session.arm.l1, result.session.arm.l2)
        replicates = [er.M_x[:n_shown], er.D_x[:n_shown], er.K_x[:n_shown]]
    arm = result.session.arm
    q = ep.q
    truth: list[np.ndarray | None] = [None, None, None]
    if result.session.pi_truth is not None:
        truth[0] = endpoint_impedance(inertia_matrix(q, result.session.pi_truth), q, arm.l1, arm.l2)
    if "truth" in summary and summary["truth"]["D_q"] is not None:
        truth[1] = endpoint_impedance(np.array(summary["truth"]["D_q"]), q, arm.l1, arm.l2)
        truth[2] = endpoint_impedance(np.array(summary["truth"]["K_q"]), q, arm.l1, arm.l2)
    panels = (
        ("inertia $M_x$", ep.M_x, "kg"),
        ("damping $D_x$", ep.D_x, "N s/m"),
        ("stiffness $K_x$", ep.K_x, "N/m"),
    )
    fig = Figure(figsize=(12, 4.4), layout="constrained")
    axes = fig.subplots(1, 3)
    for ax, (name, matrix, unit), true, reps in zip(axes, panels, truth, replicates, strict=True):
        if reps is not None:
            for rep in reps:
                rp = ellipse(rep)
                ax.plot(rp[:, 0], rp[:, 1], color="tab:blue", linewidth=0.5, alpha=0.15)
            ax.plot(  # legend entry, drawn more visibly than the thin lines themselves
                [],
                [],
                color="tab:blue",
                linewidth=1.0,
                alpha=0.4,
                label=f"bootstrap replicates ({reps.shape[0]} of {bootstrap.n_boot})",
            )
        pts = ellipse(matrix)
        ax.plot(pts[:, 0], pts[:, 1], color="tab:blue", label="estimated")
        if true is not None:
            tp = ellipse(true)
            ax.plot(tp[:, 0], tp[:, 1], color="k", linestyle="--", label="true")
        ax.axhline(0.0, color="0.6", linewidth=0.5)
        ax.axvline(0.0, color="0.6", linewidth=0.5)
        ax.set_aspect("equal", adjustable="datalim")
        if np.linalg.eigvalsh(0.5 * (matrix + matrix.T))[0] <= 0.0:
            name += " (not positive definite: radii = |eigenvalues|)"
        _style(ax, f"$x_1$ ({unit})", f"$x_2$ ({unit})", name)
    # one legend below the panels: inside an axis it covers the ellipses
    handles, labels = {}, []
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in handles:
                handles[lab] = h
                labels.append(lab)
    fig.legend(
        [handles[lab] for lab in labels], labels, loc="outside lower center", ncol=len(labels)
    )
    title = (
        f"Endpoint ellipses at the onset position x = [{_coord(ep.x[0])}, {_coord(ep.x[1])}] m "
        "(shoulder frame)"
    )
    if bootstrap is not None and n_shown > 0:
        title += (
            "\nthin: ellipses of bootstrap replicates over trials (resampled static and "
            f"dynamic trials, {ISOLATION_NOTES[bootstrap.isolation]})"
        )
    fig.suptitle(title)
    return fig


def _errorbar_elements(ax, T_ms, mean, sd, elements, name) -> None:
    for i, j in elements:
        ax.errorbar(
            T_ms,
            mean[:, i, j],
            yerr=sd[:, i, j],
            marker="o",
            markersize=3,
            capsize=2,
            label=f"${name}_{{{i + 1}{j + 1}}}$",
        )


def figure_t_est_sweep(result: AnalysisResult, sweep: IntervalSweep | None = None) -> Figure:
    """Estimates against the estimation interval T_est (Figure 12).

    pi (static task; one estimate per T_est), D_q and K_q (dynamic task; mean
    and SD over the sliding windows as error bars); vertical lines at the
    configured T_est.
    """
    sweep = t_est_sweep(result) if sweep is None else sweep
    cfg = result.config
    dy = result.dynamic_estimate
    size = int(dy.windows[0, 1] - dy.windows[0, 0])  # config value or all trials if fewer
    fig = Figure(figsize=(14, 4.4), layout="constrained")
    axes = fig.subplots(1, 3)
    ax = axes[0]
    for k in range(sweep.pi.shape[1]):
        ax.plot(
            sweep.T_static * 1e3,
            sweep.pi[:, k],
            marker="o",
            markersize=3,
            label=rf"$\hat\pi_{k + 1}$",
        )
    _vline(ax, cfg.T_est_static * 1e3, f"$T_{{est}}$ = {cfg.T_est_static * 1e3:.0f} ms")
    _style(ax, "$T_{est}$ (ms)", r"$\hat\pi$ (kg m²)", "base inertial parameters (static task)")
    T_ms = sweep.T_dynamic * 1e3
    dyn = (
        (axes[1], sweep.D_mean, sweep.D_sd, _D_ELEMENTS, "D", "N m s/rad", "damping $D_q$"),
        (axes[2], sweep.K_mean, sweep.K_sd, _K_ELEMENTS, "K", "N m/rad", "stiffness $K_q$"),
    )
    for ax, mean, sd, elements, name, unit, title in dyn:
        _errorbar_elements(ax, T_ms, mean, sd, elements, name)
        _vline(ax, cfg.T_est_dynamic * 1e3, f"$T_{{est}}$ = {cfg.T_est_dynamic * 1e3:.0f} ms")
        _style(ax, "$T_{est}$ (ms)", f"${name}_q$ ({unit})", f"{title} (dynamic task)")
    for ax in axes:
        ax.legend(fontsize="small")
    fig.suptitle(
        "Estimates against the estimation interval (dynamic: mean ± SD over "
        f"{dy.n_windows} windows of {size} trials)"
    )
    return fig


# ----------------------------------------------------------------------------- markdown


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    return lines + ["| " + " | ".join(r) + " |" for r in rows]


def _mean_sd(mean, sd, fmt: str) -> str:
    return f"{_fmt(mean, fmt)} ({_spread(sd, fmt)})"


def _interval(bounds, fmt: str) -> str:
    return f"[{_fmt(bounds[0], fmt)}, {_fmt(bounds[1], fmt)}]"


def parameter_rows(summary: dict) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the parameter table of ``summary.md``.

    pi with 4 decimals and its standard error; D (3 decimals) and K (2
    decimals) as mean (SD) over windows; the bootstrap interval
    ``[lower, upper]`` next to the estimate when the summary has one
    (``pi_ci``, ``D_ci``, ``K_ci``); truth and NAE (%) columns when the
    summary has truth.
    """
    truth, err = summary.get("truth"), summary.get("nae")
    has_ci = "pi_ci" in summary
    header = ["parameter", "unit", "estimate"]
    if has_ci:
        header.append(f"{summary['bootstrap']['level'] * 100:g} % interval")
    if truth is not None:
        header += ["truth", "NAE (%)"]
    rows = []
    for k in range(3):
        row = [
            f"π{k + 1}",
            "kg m²",
            f"{_fmt(summary['pi'][k], '.4f')} (SE {_spread(summary['pi_se'][k], '.1e')})",
        ]
        if has_ci:
            row.append(_interval(summary["pi_ci"][k], ".4f"))
        if truth is not None:
            row += [_fmt(truth["pi"][k], ".4f"), _fmt(err["pi"][k], ".2f")]
        rows.append(row)
    for name, unit, fmt, elements in (
        ("D", "N m s/rad", ".3f", _D_ELEMENTS),
        ("K", "N m/rad", ".2f", _K_ELEMENTS),
    ):
        key = f"{name}_q"
        for i, j in elements:
            row = [
                f"{name}{i + 1}{j + 1}",
                unit,
                _mean_sd(summary[key][i][j], summary[f"{key}_sd"][i][j], fmt),
            ]
            if has_ci:
                row.append(_interval(summary[f"{name}_ci"][i][j], fmt))
            if truth is not None and truth[key] is None:  # the file holds the true pi only
                row += ["–", "–"]
            elif truth is not None:
                row += [
                    _fmt(truth[key][i][j], fmt),
                    _mean_sd(err[key][i][j], err[f"{key}_sd"][i][j], ".2f"),
                ]
            rows.append(row)
    for a, fc in enumerate(summary["cutoff_hz"]):
        row = [f"f_c,HP,{a + 1}", "Hz", _fmt(fc, ".2f")]
        row += ["–"] if has_ci else []
        rows.append(row + (["–", "–"] if truth is not None else []))
    return header, rows


_FIGURE_NOTES = {
    "esd.png": """\
- **esd.png**: averaged energy spectral densities of the jerks of unperturbed
  (ψ_UP) and perturbed (ψ_P) movements and of the feedback, ψ_FB = ψ_P − ψ_UP,
  per axis (log scale). The high-pass cut-off of the feedback jerk isolation
  (dotted line) is where ψ_FB rises above ψ_UP: below it the jerk is the
  planned movement, above it the reaction to the perturbation.""",
    "variational.png": """\
- **variational.png**: the estimated variational signals Δ = unperturbed −
  measured of every perturbed trial over the estimation interval (time 0 =
  perturbation onset), one colour per axis. With unperturbed twin trials
  (simulation) the true signals are dashed and the NRMSE (eq 42, mean (SD)
  over trials) is in the titles; good isolation puts the solid lines on the
  dashed ones.""",
    "ellipses.png": """\
- **ellipses.png**: endpoint inertia, damping and stiffness at the mean onset
  position as ellipses (axes = eigenvectors, radii = |eigenvalues| of the
  symmetric part) along the shoulder-frame axes; true ellipses dashed when
  the session has truth. With bootstrap intervals, the thin translucent
  ellipses behind the estimate are bootstrap replicates (trials resampled,
  isolation held fixed): their scatter shows the sampling uncertainty. A flat
  (line-like) stiffness ellipse means the positive semi-definite constraint
  on K is active (rank-one K).""",
    "t_est_sweep.png": """\
- **t_est_sweep.png**: how π̂ (static task), D̂ and K̂ (dynamic task; error bars:
  SD over the sliding windows) change with the estimation interval T_est.
  Estimates should be stable around the configured T_est (vertical lines).""",
}


_INTERVAL_NOTES = {
    "fixed": "The bootstrap intervals resample trials with the isolation of the unperturbed "
    "movement held fixed: they show how much the estimate varies with the sample of "
    "trials, not the isolation's error (for FJI mainly a low stiffness), so the truth "
    "can lie outside them when the isolation errs.",
    "rerun": "The bootstrap intervals resample trials (perturbed ones within their "
    "direction, and the unperturbed ones) and re-run the isolation of the unperturbed "
    "movement on every resample: they hold how much the estimate, isolation included, "
    "varies with the sample of trials. A bias that every resample shares (for FJI mainly "
    "a low stiffness) is not in them: docs/robustness.md measures their coverage.",
}


def _how_to_read(figures: list[str], T_est_dynamic_s: float, intervals: str = "") -> list[str]:
    """The report's reading notes; ``intervals``: the bootstrap's isolation ('' without)."""
    notes = [_FIGURE_NOTES[name] for name in figures if name in _FIGURE_NOTES]
    on_intervals = [_INTERVAL_NOTES[intervals], ""] if intervals else []
    return [
        "## How to read this",
        "",
        *notes,
        "",
        "Damping is well identified within the short involuntary interval, but "
        f"stiffness within {T_est_dynamic_s * 1e3:.0f} ms is only weakly identifiable "
        "(the variational position is still small there), so its spread over windows "
        "(SD), its T_est dependence and the fit matter as much as its mean: a large SD "
        "or a K̂ that still drifts at T_est means the stiffness is uncertain.",
        "",
        *on_intervals,
    ]


def warnings_markdown(summary: dict) -> list[str]:
    """The ``## Warnings`` section of ``summary.md`` (fallbacks, implausible values)."""
    warnings = summary.get("warnings") or []
    if not warnings:
        return []
    return [
        "",
        "## Warnings",
        "",
        "Fallbacks the analysis took and estimates no arm can have (docs/analysis.md, "
        '"Warnings"); read the estimates above with them.',
        "",
        *[f"- **{w['code']}**: {w['message']}" for w in warnings],
    ]


def summary_markdown(result: AnalysisResult, summary: dict, figures: list[str]) -> str:
    """Text of ``summary.md`` (``figures``: file names of the written figures)."""
    s = summary
    lines = [
        f"# Impedance estimation: participant {s['participant']}, method {s['method']}",
        "",
        f"Session: `{s['session']}`",
        "",
        "## Estimates",
        "",
        "π̂ from the static task (standard error of least squares); D̂, K̂ from the",
        f"dynamic task, mean (SD) over {s['n_windows']} sliding windows; joint space.",
        "",
    ]
    lines += _table(*parameter_rows(s))
    note = bootstrap_note(s)
    if note is not None:
        lines += ["", note + "."]
    lines += warnings_markdown(s)
    if "nrmse" in s:
        lines += [
            "",
            "## Variational dynamics (NRMSE, eq 42)",
            "",
            "Mean (SD) over perturbed trials, against the unperturbed twins.",
            "",
        ]
        rows = [[text, _mean_sd(*s["nrmse"][key], ".2f")] for key, _, text, _, _ in _VARIATIONAL]
        lines += _table(["signal", "NRMSE (%)"], rows)
    fit = s["fit"]
    lines += [
        "",
        "## Fit of the dynamic task (eq 43-45, mean over windows)",
        "",
        *_table(
            ["RSS (N² m²)", "AIC", "BIC", "k (points)", "p (parameters)"],
            [
                [
                    _fmt(fit["rss"], ".4g"),
                    _fmt(fit["aic"], ".1f"),
                    _fmt(fit["bic"], ".1f"),
                    str(fit["k"]),
                    str(fit["p"]),
                ]
            ],
        ),
        "",
        f"Solver: {s['solver']}; largest difference to the other solver relative to the "
        f"largest element: {_fmt(s['solver_cross_check'], '.2e')}.",
        "",
        "## Settings",
        "",
        *_table(
            ["setting", "value"],
            [
                ["isolation method", s["method"]],
                ["T_est static", f"{s['T_est_static_s'] * 1e3:.0f} ms"],
                ["T_est dynamic", f"{s['T_est_dynamic_s'] * 1e3:.0f} ms"],
                ["window size", f"{s['window_trials']} trials"],
                ["windows", str(s["n_windows"])],
                ["static trials (perturbed)", str(s["n_static_trials"])],
                ["dynamic trials (perturbed)", str(s["n_dynamic_perturbed"])],
                ["sample rate", f"{result.session.sample_rate_hz:g} Hz"],
            ],
        ),
        "",
        "## Figures",
        "",
        *[f"- [{name}]({name})" for name in figures],
        "",
        *_how_to_read(
            figures,
            s["T_est_dynamic_s"],
            s["bootstrap"].get("isolation", "fixed") if "pi_ci" in s else "",
        ),
    ]
    return "\n".join(lines)


# ----------------------------------------------------------------------------- entry


def write_report(
    result: AnalysisResult,
    out_dir: str | Path,
    *,
    n_boot: int | None = None,
    ci_level: float = DEFAULT_LEVEL,
    boot_seed: int = DEFAULT_SEED,
    bootstrap: BootstrapIntervals | None = None,
    boot_isolation: str = DEFAULT_BOOTSTRAP_ISOLATION,
) -> Path:
    """Write the figures, ``summary.md`` and ``summary.json`` of one analysis.

    Parameters
    ----------
    result : AnalysisResult
    out_dir : str or Path
        Created if needed; existing files of the same names are overwritten.
    n_boot : int
        Bootstrap replicates for the intervals (default: 200 re-isolating, 40 for
        mfji, 1000 with the isolation fixed,
        :func:`~hapticlab.analysis.choices.default_n_boot`); 0 leaves them out.
    ci_level : float
        Confidence level of the percentile intervals (default 0.95).
    boot_seed : int
        Seed of the replicates.
    bootstrap : BootstrapIntervals, optional
        Intervals already computed for this result; overrides the three above.
    boot_isolation : {"rerun", "fixed"}
        The isolation in the replicates
        (:func:`hapticlab.analysis.reisolation.session_intervals`).

    Returns
    -------
    Path
        Path of ``summary.md``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if n_boot is None:
        n_boot = default_n_boot(boot_isolation, result.config.method)
    if bootstrap is None and n_boot:
        bootstrap = session_intervals(result, n_boot, ci_level, boot_seed, boot_isolation)
    summary = result_summary(result, n_boot=n_boot, bootstrap=bootstrap)
    figures = []
    spectra = result.dynamic.isolation.spectra
    if _has_spectra(spectra):
        figures.append(_save(figure_esd(spectra), out / "esd.png").name)
    figures.append(_save(figure_variational(result, summary), out / "variational.png").name)
    figures.append(_save(figure_ellipses(result, summary, bootstrap), out / "ellipses.png").name)
    figures.append(_save(figure_t_est_sweep(result), out / "t_est_sweep.png").name)
    (out / "summary.json").write_text(
        json.dumps(json_safe(summary), indent=2, allow_nan=False) + "\n"
    )
    md = out / "summary.md"
    md.write_text(summary_markdown(result, summary, figures), encoding="utf-8")
    return md
