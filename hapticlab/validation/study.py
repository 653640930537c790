"""Running the validation study: one simulated session per (configuration, run).

Each job simulates a simulation-design session (section 2.3.2: 100 static
trials; 60 perturbed reaches each with its unperturbed twin), analyses it with
FJI, GOM and ERD under the same conditions (T_est = 115 ms), and stores what
the tables and figures need as one JSON file per job in ``DIR/runs``. Jobs are
independent and run through :func:`hapticlab.parallel.map_unordered` (this
process, a process pool, or any ``concurrent.futures.Executor``: a
``dask.distributed`` client's ``get_executor()`` runs them on a cluster).
Finished jobs are skipped when the study is run again, so an interrupted study
continues where it stopped.

Run ``r`` of every configuration uses the same seed (common random numbers),
so differences between configurations are not blurred by different noise.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hapticlab.analysis.isolation import twin_reference
from hapticlab.analysis.metrics import nrmse_per_sample
from hapticlab.analysis.model_response import simulated_fit
from hapticlab.analysis.null_trials import null_calibration
from hapticlab.analysis.pipeline import AnalysisConfig, analyze_session, samples
from hapticlab.analysis.summary import result_summary
from hapticlab.parallel import map_unordered
from hapticlab.session import read_session
from hapticlab.sim.linear_arm import LinearArmParameters
from hapticlab.sim.neuromechanical import NeuromechanicalParameters
from hapticlab.sim.session import SimulationConfig, simulate_session
from hapticlab.validation.configurations import CONFIGURATIONS

METHODS = ("fji", "rfji", "afji", "mfji", "jfit", "gom", "erd")
"""Methods compared on the same data (section 3.1.3; rfji, afji, mfji are hapticlab's, issue 7)."""
NULL_METHODS = ("fji", "rfji", "gom")
"""Methods whose error is measured on null trials (ERD's is the movement itself)."""
FIT_METHODS = ("fji", "rfji", "afji", "mfji", "gom")
"""Methods of Table 2 (the estimated model is simulated back for these)."""
BOOTSTRAP_REPLICATES = 1000
"""Replicates of the bootstrap intervals whose coverage of the truth is measured."""
ESD_MAX_HZ = 20.0
TP_STEP = 4
"""Keep every 4th sample of the NRMSE(t_p) curves (1 ms at 4 kHz)."""


class StudyError(RuntimeError):
    """Some runs of a study failed; the finished ones are saved."""


@dataclass(frozen=True)
class Job:
    """One simulated session of the study."""

    configuration: str
    run: int
    seed: int
    arm: str

    @property
    def name(self) -> str:
        return f"{self.configuration}-run{self.run:02d}"


def arm_parameters(arm: str):
    """Parameters of the named arm model (``linear`` or ``neuromechanical``)."""
    if arm == "linear":
        return LinearArmParameters()
    if arm == "neuromechanical":
        return NeuromechanicalParameters()
    raise ValueError(f"unknown arm model {arm!r}; known: linear, neuromechanical")


def _mean_sd(values) -> list[float]:
    v = np.asarray(values, dtype=float)
    return [float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0]


def analyse_session(path: Path, with_fit: bool) -> dict:
    """NRMSE, NRMSE(t_p), ESDs, NAE and (optionally) the simulated-back fit of one session."""
    session = read_session(path, with_truth=False)
    out: dict = {"nrmse": {}, "nrmse_tp": {}, "nae": {}, "fit": {}, "null": {}, "coverage": {}}
    for method in METHODS:
        result = analyze_session(session, AnalysisConfig(method=method))
        # the fixed-isolation intervals: re-running every method's isolation in every
        # replicate of every session would cost the study hours (docs/analysis.md)
        summary = result_summary(result, n_boot=BOOTSTRAP_REPLICATES, boot_isolation="fixed")
        ct = result.dynamic.conditioned
        sl = slice(ct.lead, ct.lead + samples(result.config.T_est_dynamic, session.sample_rate_hz))
        truth = twin_reference(ct).unperturbed[:, sl]
        est = result.dynamic.isolation.unperturbed[:, sl]
        meas = ct.window[:, sl]
        out["nrmse"][method] = {}
        out["nrmse_tp"][method] = {}
        for k in ("x", "xd", "xdd", "u_ext"):
            per = (
                nrmse_per_sample(
                    getattr(truth, k) - getattr(meas, k), getattr(est, k) - getattr(meas, k)
                )
                * 100
            )
            out["nrmse"][method][k] = _mean_sd(per.mean(axis=1))
            out["nrmse_tp"][method][k] = per.mean(axis=0)[::TP_STEP].tolist()
        nae = summary["nae"]
        out["nae"][method] = {
            "pi": nae["pi"],
            "D": np.ravel(nae["D_q"]).tolist(),
            "D_sd": np.ravel(nae["D_q_sd"]).tolist(),
            "K": np.ravel(nae["K_q"]).tolist(),
            "K_sd": np.ravel(nae["K_q_sd"]).tolist(),
        }
        if method == "fji":
            sp = result.dynamic.isolation.spectra
            band = sp.freqs <= ESD_MAX_HZ
            out["esd"] = {
                "freqs": sp.freqs[band].tolist(),
                "psi_up": sp.psi_up[band].tolist(),
                "psi_p": sp.psi_p[band].tolist(),
                "cutoff_hz": sp.cutoff_hz.tolist(),
            }
            out["t_p_ms"] = (np.arange(sl.stop - sl.start)[::TP_STEP] * ct.dt * 1e3).tolist()
        if method in NULL_METHODS:
            n_est = sl.stop - sl.start
            ne = null_calibration(session, ct, session.apparatus, method, result.cutoff_hz, n_est)
            out["null"][method] = {
                k: {
                    "rms": ne.rms[k].tolist(),
                    "bias_z": (
                        ne.bias[k] / np.where(ne.bias_se[k] > 0, ne.bias_se[k], np.inf)
                    ).tolist(),
                }
                for k in ("x", "xd", "xdd", "u_ext")
            }
        out["coverage"][method] = _coverage(summary)
        if with_fit and method in FIT_METHODS:
            fit = simulated_fit(result)
            out["fit"][method] = {k: _mean_sd(getattr(fit, k)) for k in ("rss", "aic", "bic")}
    # the bootstrap's coverage with the exact unperturbed movement (the twin): what is left
    # is sampling variation and the arm's departure from the impedance model
    twin = analyze_session(session, AnalysisConfig(method="twin"))
    out["coverage"]["twin"] = _coverage(
        result_summary(twin, n_boot=BOOTSTRAP_REPLICATES, boot_isolation="fixed")
    )
    peak = [
        np.linalg.norm(t.x[1:] - t.x[:-1], axis=1).max() * session.sample_rate_hz
        for t in session.dynamic
        if not t.perturbed
    ]
    out["peak_velocity"] = _mean_sd(peak)
    return out


def _coverage(summary: dict) -> dict:
    """Whether each bootstrap interval covers the simulated truth, per element."""
    out = {}
    truth = summary.get("truth")
    if truth is None:
        return out
    for group, key in (("pi", "pi"), ("D", "D_q"), ("K", "K_q")):
        ci = summary.get(f"{group}_ci")
        if ci is None:
            continue
        ci = np.asarray(ci, dtype=float)  # (..., 2): lower, upper
        lo, hi = ci[..., 0], ci[..., 1]
        t = np.asarray(truth[key], dtype=float)
        keep = [0, 1, 3] if group == "K" else slice(None)  # K is symmetric: K12 = K21
        lo, hi, t = (np.ravel(a)[keep] for a in (lo, hi, t))
        out[group] = ((lo <= t) & (t <= hi)).tolist()
    return out


def run_job(job: Job, out_dir: str) -> dict:
    """Simulate and analyse one session; the session file is deleted afterwards."""
    start = time.perf_counter()
    config = CONFIGURATIONS[job.configuration].apply(
        SimulationConfig(seed=job.seed, arm=arm_parameters(job.arm))
    )
    with tempfile.TemporaryDirectory(dir=out_dir) as folder:
        path = Path(folder) / f"{job.name}.h5"
        simulate_session(path, config)
        result = analyse_session(path, with_fit=job.configuration == "original")
    result.update(
        {
            "configuration": job.configuration,
            "run": job.run,
            "seed": job.seed,
            "arm": job.arm,
            "elapsed_s": time.perf_counter() - start,
        }
    )
    return result


def result_path(out_dir: Path, job: Job) -> Path:
    return out_dir / "runs" / f"{job.name}.json"


def _save(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.part")
    tmp.write_text(json.dumps(data))
    os.replace(tmp, path)  # atomic: an interrupted write leaves no half file


def plan(configurations: Sequence[str], runs: int, seed: int, arm: str) -> list[Job]:
    """All jobs of a study: run ``r`` of every configuration has seed ``seed + r``."""
    return [Job(c, r, seed + r, arm) for c in configurations for r in range(runs)]


def run_study(
    jobs: Sequence[Job],
    out_dir: str | Path,
    workers: int = 1,
    executor: Executor | None = None,
    progress: Callable[[str], None] = print,
) -> list[dict]:
    """Run the jobs not finished yet and return the results of all of them.

    Parameters
    ----------
    jobs : sequence of Job
    out_dir : path
        Study folder; results go to ``out_dir/runs/<job>.json``.
    workers : int
        Processes of the default executor (ignored if ``executor`` is given);
        1 runs the jobs in this process.
    executor : concurrent.futures.Executor, optional
        Any executor, e.g. ``dask.distributed.Client(...).get_executor()``.
    progress : callable
        Receives one line per finished job.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    todo = [j for j in jobs if not result_path(out, j).exists()]
    done = len(jobs) - len(todo)
    if done:
        progress(f"{done} of {len(jobs)} runs already done in {out / 'runs'}; continuing")
    start = time.perf_counter()

    failed: list[str] = []

    def report(job: Job, data: dict | BaseException, k: int) -> None:
        elapsed = time.perf_counter() - start
        eta = elapsed / k * (len(todo) - k)
        if isinstance(data, BaseException):
            failed.append(f"{job.name}: {type(data).__name__}: {data}")
            progress(f"[{done + k}/{len(jobs)}] {job.name} FAILED: {type(data).__name__}: {data}")
            return
        _save(result_path(out, job), data)
        progress(
            f"[{done + k}/{len(jobs)}] {job.name} done in {data['elapsed_s']:.0f} s "
            f"(elapsed {elapsed:.0f} s, about {eta:.0f} s left)"
        )

    if todo:
        results = map_unordered(
            run_job, [(job, str(out)) for job in todo], workers=workers, executor=executor
        )
        for k, (i, data) in enumerate(results, 1):
            report(todo[i], data, k)
    if failed:
        raise StudyError(
            f"{len(failed)} of {len(jobs)} runs failed (the others are kept; run again to "
            "retry only the failed ones):\n  " + "\n  ".join(failed)
        )
    return [json.loads(result_path(out, j).read_text()) for j in jobs]
