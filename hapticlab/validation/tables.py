"""Aggregation of the study's runs into the paper's Tables 1 and 2.

Cross-simulation mean (SD) as in section 3: the mean of the within-simulation
means and the mean of the within-simulation SDs.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from hapticlab.validation import paper_values as paper
from hapticlab.validation.configurations import CONFIGURATIONS

SIGNALS = paper.SIGNALS
PARAMETERS = paper.PARAMETERS


@dataclass
class StudySummary:
    """Aggregated results.

    Attributes
    ----------
    runs : dict
        Configuration -> number of runs.
    table1 : dict
        method -> configuration -> signal -> (mean, SD), NRMSE %.
    table2a : dict
        method -> parameter -> (mean, SD), NAE % (original configuration).
    table2b : dict
        method -> "rss"/"aic"/"bic" -> (mean, SD) (original configuration).
    cutoff_hz : (2, 2) array
        Between-simulation mean and SD of the FJI cut-offs per axis (original).
    esd : dict
        Mean ESDs over runs (original): freqs, psi_up, psi_p.
    nrmse_tp : dict
        method -> signal -> (t_p_ms, mean NRMSE % over runs) (original).
    peak_velocity : dict
        configuration -> (mean, SD) m/s.
    arm : str
    table1_runs : dict
        method -> configuration -> signal -> per-run mean NRMSE %, in run
        order (for paired comparisons between methods on the same data).
    k_nae_runs : dict
        method -> configuration -> per-run mean NAE % of K11, K12, K22.
    null : dict
        method -> configuration -> signal -> axis RMS error on null trials
        (mean over runs; SI units) and ``bias_z`` (mean |bias| / SE).
    coverage : dict
        method -> parameter group (pi, D, K) -> (covered, total) of the
        bootstrap intervals over all runs and elements.
    """

    runs: dict
    table1: dict
    table2a: dict
    table2b: dict
    cutoff_hz: np.ndarray | None
    esd: dict | None
    nrmse_tp: dict
    peak_velocity: dict
    arm: str = ""
    extra: dict = field(default_factory=dict)
    table1_runs: dict = field(default_factory=dict)
    k_nae_runs: dict = field(default_factory=dict)
    null: dict = field(default_factory=dict)
    coverage: dict = field(default_factory=dict)


def _cross(values: list[list[float]]) -> tuple[float, float]:
    """Mean of the within-run means, mean of the within-run SDs."""
    a = np.asarray(values, dtype=float)
    return float(a[:, 0].mean()), float(a[:, 1].mean())


def summarise(results: list[dict]) -> StudySummary:
    """Aggregate the per-run results of :func:`hapticlab.validation.study.run_study`."""
    by_config: dict[str, list[dict]] = defaultdict(list)
    for r in results:
        by_config[r["configuration"]].append(r)
    table1: dict = defaultdict(dict)
    table1_runs: dict = defaultdict(dict)
    k_nae_runs: dict = defaultdict(dict)
    null: dict = defaultdict(dict)
    coverage: dict = defaultdict(lambda: defaultdict(lambda: [0, 0]))
    for cfg, runs in by_config.items():
        runs = sorted(runs, key=lambda r: r["run"])
        for method in runs[0]["nrmse"]:
            table1[method][cfg] = {
                s: _cross([r["nrmse"][method][s] for r in runs]) for s in SIGNALS
            }
            table1_runs[method][cfg] = {
                s: [r["nrmse"][method][s][0] for r in runs] for s in SIGNALS
            }
            k_nae_runs[method][cfg] = [
                float(np.mean(np.asarray(r["nae"][method]["K"])[[0, 1, 3]])) for r in runs
            ]
        for method in runs[0].get("null", {}):
            null[method][cfg] = {
                s: {
                    "rms": np.mean([r["null"][method][s]["rms"] for r in runs], axis=0).tolist(),
                    "bias_z": np.mean(
                        [np.abs(r["null"][method][s]["bias_z"]) for r in runs], axis=0
                    ).tolist(),
                }
                for s in SIGNALS
            }
        for r in runs:
            for method, groups in r.get("coverage", {}).items():
                for group, flags in groups.items():
                    cell = coverage[method][group]
                    cell[0] += int(np.sum(flags))
                    cell[1] += int(np.size(flags))
    original = by_config.get("original", [])
    table2a: dict = {}
    table2b: dict = {}
    cutoff = esd = None
    nrmse_tp: dict = {}
    if original:
        for method in original[0]["nae"]:
            rows = {}
            pis = np.array([r["nae"][method]["pi"] for r in original])
            for i in range(3):
                rows[f"pi{i + 1}"] = (
                    float(pis[:, i].mean()),
                    float(pis[:, i].std(ddof=1)) if len(original) > 1 else 0.0,
                )
            for key in ("D", "K"):
                m = np.array([r["nae"][method][key] for r in original])
                sd = np.array([r["nae"][method][f"{key}_sd"] for r in original])
                for i, el in enumerate(("11", "12", "21", "22")):
                    rows[f"{key}{el}"] = (float(m[:, i].mean()), float(sd[:, i].mean()))
            table2a[method] = rows
        for method in original[0]["fit"]:
            table2b[method] = {
                k: _cross([r["fit"][method][k] for r in original]) for k in ("rss", "aic", "bic")
            }
        cuts = np.array([r["esd"]["cutoff_hz"] for r in original])
        cutoff = np.stack(
            [cuts.mean(axis=0), cuts.std(axis=0, ddof=1) if len(cuts) > 1 else np.zeros(2)]
        )
        esd = {
            "freqs": np.asarray(original[0]["esd"]["freqs"]),
            "psi_up": np.mean([r["esd"]["psi_up"] for r in original], axis=0),
            "psi_p": np.mean([r["esd"]["psi_p"] for r in original], axis=0),
        }
        t = np.asarray(original[0]["t_p_ms"])
        for method in original[0]["nrmse_tp"]:
            nrmse_tp[method] = {
                s: (t, np.mean([r["nrmse_tp"][method][s] for r in original], axis=0))
                for s in SIGNALS
            }
    peak = {cfg: _cross([r["peak_velocity"] for r in runs]) for cfg, runs in by_config.items()}
    return StudySummary(
        runs={cfg: len(runs) for cfg, runs in by_config.items()},
        table1=dict(table1),
        table2a=table2a,
        table2b=table2b,
        cutoff_hz=cutoff,
        esd=esd,
        nrmse_tp=nrmse_tp,
        peak_velocity=peak,
        arm=results[0]["arm"] if results else "",
        table1_runs=dict(table1_runs),
        k_nae_runs=dict(k_nae_runs),
        null=dict(null),
        coverage={m: {g: tuple(c) for g, c in v.items()} for m, v in coverage.items()},
    )


def ordered_configs(summary: StudySummary) -> list[str]:
    return [c for c in CONFIGURATIONS if c in summary.runs]


def fmt(pair, digits: int = 2) -> str:
    """``mean (SD)``; ``-`` when missing."""
    if pair is None:
        return "-"
    mean, sd = pair
    if sd is None:
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ({sd:.{digits}f})"
