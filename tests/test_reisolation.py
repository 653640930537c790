"""The bootstrap with the isolation re-run in every replicate (issue 16 item 4).

On the test bed's small case (20 perturbed reaches with twins, 2 null reaches):
the re-isolating intervals are wider than the fixed-isolation ones where the
isolation errs with the sample of trials; they are reproducible by seed and do
not depend on the number of worker processes; the resampled task and session
hold the drawn trials; and a coverage smoke test with an isolation whose error
depends on the unperturbed trials drawn, where the fixed-isolation intervals
miss the exact-isolation value far more often than the re-isolating ones.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from hapticlab.analysis.bootstrap import bootstrap_result
from hapticlab.analysis.choices import ISOLATION_METHODS, default_n_boot
from hapticlab.analysis.conditioning import Kinematics
from hapticlab.analysis.isolation import Isolation, twin_reference
from hapticlab.analysis.pipeline import AnalysisConfig, TaskEstimator, analyze_session
from hapticlab.analysis.reisolation import (
    WindowEstimator,
    bootstrap_reisolated,
    direction_strata,
    drawn_stratified,
    resample_session,
    resample_task,
    session_intervals,
    stratum_scale,
)
from hapticlab.cli import main
from hapticlab.registry import UnknownChoiceError
from hapticlab.session import read_session
from hapticlab.sim import testbed as tb


@pytest.fixture(scope="module")
def small_path(tmp_path_factory):
    return tb.write_case(tb.SMALL, tmp_path_factory.mktemp("testbed") / "small.h5")


@pytest.fixture(scope="module")
def session(small_path):
    return read_session(small_path, with_truth=True)


@pytest.fixture(scope="module")
def gom(session):
    return analyze_session(session, AnalysisConfig(method="gom"))


def _width(b) -> np.ndarray:
    return np.concatenate(
        [(b.D_ci[..., 1] - b.D_ci[..., 0]).ravel(), (b.K_ci[..., 1] - b.K_ci[..., 0]).ravel()]
    )


@pytest.fixture(scope="module")
def fji(session):
    return analyze_session(session, AnalysisConfig(method="fji"))


def test_rerun_intervals_are_wider_where_the_isolation_errs(fji):
    # FJI's cut-offs come from the ESDs of the trials (eq 24): they change with every
    # resample, and with them the isolated movement
    fixed = bootstrap_result(fji, 200, seed=0)
    rerun = bootstrap_reisolated(fji, 30, seed=0)
    assert rerun.isolation == "rerun" and fixed.isolation == "fixed"
    assert rerun.n_boot == 30 and rerun.n_failed == 0
    assert np.mean(_width(rerun)[:4] / _width(fixed)[:4]) > 1.3  # the D intervals
    se_ratio = rerun.D_se / fixed.D_se
    assert np.mean(se_ratio) > 1.3 and np.min(se_ratio) > 1.0, se_ratio
    assert rerun.n_dynamic_trials == 20 and rerun.n_unperturbed_trials == 22
    assert "isolation re-run in every replicate" in rerun.description()


def test_rerun_is_reproducible_by_seed_and_independent_of_workers(gom):
    a = bootstrap_reisolated(gom, 12, seed=3)
    b = bootstrap_reisolated(gom, 12, seed=3, workers=2)
    np.testing.assert_array_equal(a.K_boot, b.K_boot)
    np.testing.assert_array_equal(a.D_ci, b.D_ci)
    np.testing.assert_array_equal(a.pi_boot, b.pi_boot)
    c = bootstrap_reisolated(gom, 12, seed=4)
    assert not np.array_equal(a.K_boot, c.K_boot)


def test_session_intervals_choose_the_isolation_and_check_it(gom):
    assert session_intervals(gom, 0) is None
    assert session_intervals(gom, 20, isolation="fixed").isolation == "fixed"
    assert session_intervals(gom, 4, isolation="rerun").isolation == "rerun"
    with pytest.raises(UnknownChoiceError, match="rerun"):
        session_intervals(gom, 20, isolation="bogus")
    with pytest.raises(ValueError, match="n_boot"):
        bootstrap_reisolated(gom, 1)
    assert default_n_boot("rerun") == 200 and default_n_boot("fixed") == 1000
    assert default_n_boot("rerun", "mfji") == 40 and default_n_boot("rerun", "fji") == 200
    assert default_n_boot("fixed", "mfji") == 1000


def test_resampled_task_and_session_hold_the_drawn_trials(gom, session):
    ct = gom.dynamic.conditioned
    p = np.array([3, 0, 0, 7] + list(range(8, 24)))[:20] % ct.n_perturbed
    u = np.array([1, 1, 5])
    r = resample_task(ct, p, u)
    order = np.sort(p)
    np.testing.assert_array_equal(r.index, ct.index[order])
    np.testing.assert_array_equal(r.window.x, ct.window.x[order])
    assert r.jerk[0] is ct.jerk[0] and r.jerk[1] is ct.jerk[0]
    np.testing.assert_array_equal(r.up_index, ct.up_index[[1, 1, 5]])
    assert len(r.up_jerk) == 3 and r.up_crossing.shape == (3,)
    view = resample_session(session, "dynamic", p, u)
    assert view.static == [] and len(view.dynamic) == 23
    unpert = [t for t in view.trials("dynamic") if not t.perturbed]
    assert [t.index for t in unpert] == r.up_index.tolist()  # what null_task relies on
    assert len(session.dynamic) > 23  # the original is untouched


def test_direction_strata_keep_the_design_balanced():
    angle = np.repeat(np.arange(5) * 0.3, 3)
    angle = np.append(angle, [2.0])  # one direction with a single trial
    strata = direction_strata(angle)
    assert strata.max() == 5 and np.sum(strata == strata[-1]) == 1
    drawn = drawn_stratified(np.random.default_rng(0), strata, 50)
    for row in drawn:
        np.testing.assert_array_equal(np.bincount(strata[row]), np.bincount(strata))
    assert stratum_scale(np.zeros(10, int)) == 1.0
    assert stratum_scale(np.repeat(np.arange(10), 2)) == pytest.approx(np.sqrt(19 / 10))
    every_one = direction_strata(np.arange(6) * 0.5)
    assert np.all(every_one == 0)  # singletons pooled: the plain bootstrap


def test_window_estimator_equals_the_pipeline_estimate(gom):
    ct = gom.dynamic.conditioned
    arm = gom.session.arm
    est = WindowEstimator(ct, gom.pi, arm.l1, arm.l2, gom.dynamic_estimate.n_samples, 20)
    e = est(gom.dynamic.isolation)
    np.testing.assert_allclose(e.K, gom.dynamic_estimate.K, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(e.D, gom.dynamic_estimate.D, rtol=1e-4, atol=1e-6)


# ----------------------------------------------------------------------------- coverage smoke

ERROR_SD = 0.5
"""SD of the per-unperturbed-trial factor z_j of the test method (its mean over 22
trials scales the isolated variational kinematics by about 1 +- 0.1)."""


def _scaled_twin(ct, context):
    """The twin reference with the variational kinematics scaled by ``1 + mean_j z_j``.

    ``z_j`` is fixed per unperturbed trial (its execution index and a seed), so the
    isolation's error depends on which unperturbed trials the task holds, as the
    ESDs of FJI or the null trials of aFJI do; the force is left exact, so D and K
    scale by about ``1 / (1 + mean z)``.
    """
    twin = twin_reference(ct).unperturbed
    z = np.random.default_rng(_scaled_twin.seed * 100003 + ct.up_index).standard_normal(
        ct.up_index.size
    )
    a = ERROR_SD * float(np.mean(z))
    w = ct.window

    def scaled(star, measured):
        return measured + (1.0 + a) * (star - measured)

    kin = Kinematics(
        scaled(twin.x, w.x), scaled(twin.xd, w.xd), scaled(twin.xdd, w.xdd), twin.u_ext
    )
    return Isolation("scaled_twin", kin)


_scaled_twin.seed = 0


@pytest.fixture
def scaled_twin():
    ISOLATION_METHODS.add("scaled_twin", _scaled_twin, label="scaled twin", needs_twins=True)
    yield "scaled_twin"
    ISOLATION_METHODS.remove("scaled_twin")


def test_coverage_smoke_rerun_holds_what_fixed_misses(session, scaled_twin):
    # each seed: the session with an isolation that errs by a draw depending on its
    # unperturbed trials; the target is the exact isolation's (the twin's) estimate
    exact = analyze_session(session, AnalysisConfig(method="twin"))
    upper = np.triu_indices(2)
    target = np.concatenate([exact.D_q.ravel(), exact.K_q[upper]])
    base = analyze_session(session, AnalysisConfig(method=scaled_twin))
    ct = base.dynamic.conditioned
    hits: dict[str, list] = {"fixed": [], "rerun": []}
    for seed in range(12):
        _scaled_twin.seed = seed
        estimator = TaskEstimator(session, ct, base.pi, base.config)
        task, est = estimator.analysis(_scaled_twin(ct, None))
        result = replace(base, dynamic=task, dynamic_estimate=est)
        for name, b in (
            ("fixed", bootstrap_result(result, 100, seed=seed)),
            ("rerun", bootstrap_reisolated(result, 40, seed=seed)),
        ):
            lo = np.concatenate([b.D_ci[..., 0].ravel(), b.K_ci[..., 0][upper]])
            hi = np.concatenate([b.D_ci[..., 1].ravel(), b.K_ci[..., 1][upper]])
            hits[name] += list((lo <= target) & (target <= hi))
    fixed, rerun = np.mean(hits["fixed"]), np.mean(hits["rerun"])
    assert rerun >= 0.8, (fixed, rerun)
    assert fixed <= 0.5, (fixed, rerun)


def test_cli_reruns_the_isolation_by_default(small_path, tmp_path, capsys):
    out = tmp_path / "r.json"
    argv = ["analyze", str(small_path), "--method", "gom", "--json", str(out)]
    assert main([*argv, "--bootstrap", "8"]) == 0
    text = capsys.readouterr().out
    assert "8 replicates (seed 0), isolation re-run in every replicate" in text
    b = json.loads(out.read_text())["bootstrap"]
    assert b["isolation"] == "rerun" and b["n_failed"] == 0 and b["n_unperturbed_trials"] == 22
    assert main([*argv, "--bootstrap", "20", "--bootstrap-isolation", "fixed"]) == 0
    assert "isolation held fixed" in capsys.readouterr().out
    with pytest.raises(SystemExit):  # argparse: not one of the choices
        main([*argv, "--bootstrap-isolation", "both"])
