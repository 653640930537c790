"""Residual feedback jerk isolation (rfji), trigger crossings and null trials (issue 7)."""

from dataclasses import replace

import numpy as np
import pytest

from hapticlab.analysis.conditioning import (
    ConditionedTask,
    Kinematics,
    trigger_crossing,
    trigger_level,
)
from hapticlab.analysis.null_trials import null_calibration
from hapticlab.analysis.pipeline import AnalysisConfig, analyze_session, samples
from hapticlab.analysis.residual_jerk import residual_jerk_isolation, residual_jerks
from hapticlab.analysis.summary import result_summary
from hapticlab.session import read_session


def test_trigger_crossing_interpolates_between_samples():
    x2 = np.array([0.30, 0.35, 0.38, 0.42, 0.45])
    assert trigger_crossing(x2, 0.40) == pytest.approx(2.5)
    assert trigger_crossing(x2, 0.30) == 0.0
    assert np.isnan(trigger_crossing(x2, 0.5))


def test_trigger_level_is_inside_every_trials_interval():
    before = np.array([0.3990, 0.3995, 0.3981])
    at = np.array([0.4004, 0.4010, 0.4002])
    level = trigger_level(before, at)
    assert np.all(before < level) and np.all(level <= at)
    # intervals that do not intersect: the median of the midpoints
    assert trigger_level(np.array([0.39, 0.41]), np.array([0.395, 0.42])) == pytest.approx(
        np.median([0.3925, 0.415])
    )


def _bump(n: int, centre: float, width: float) -> np.ndarray:
    t = np.arange(n, dtype=float)
    g = np.exp(-0.5 * ((t - centre) / width) ** 2)
    return np.stack([g, -0.5 * g], axis=1)


def _task(jerk, crossing, up_jerk, up_crossing, twin=None) -> ConditionedTask:
    n = len(jerk)
    win = np.zeros((n, 10, 2))
    return ConditionedTask(
        task="dynamic",
        mode="admittance",
        dt=1e-3,
        index=np.arange(n),
        onset=np.full(n, 100),
        angle=np.zeros(n),
        block=np.zeros(n, int),
        posture=np.full((n, 2), np.nan),
        twin=np.full(n, -1) if twin is None else np.asarray(twin),
        lead=5,
        window=Kinematics(win, win.copy(), win.copy(), win.copy()),
        u_pert=win.copy(),
        jerk=jerk,
        up_index=np.arange(100, 100 + len(up_jerk)),
        up_jerk=up_jerk,
        twin_window=None,
        sg_window=11,
        trigger_x2=0.4,
        crossing=np.asarray(crossing, float),
        up_crossing=np.asarray(up_crossing, float),
    )


def test_residual_removes_the_common_movement_at_fractional_alignment():
    # every record is the same smooth movement jerk, crossing at a fractional sample
    shifts = [0.0, 3.25, 7.5, 11.75]
    up = [_bump(600, 250 + s, 40.0) for s in shifts]
    up_cross = [200 + s for s in shifts]
    feedback = _bump(700, 330, 6.0) * 3.0
    pert = [_bump(700, 260.4, 40.0) + feedback]
    ct = _task(pert, [210.4], up, up_cross)
    res = residual_jerks(ct)
    # what remains of the perturbed record is its feedback jerk (up to linear interpolation)
    np.testing.assert_allclose(res.perturbed[0], feedback, atol=2e-4)
    for r in res.unperturbed:
        assert np.abs(r).max() < 2e-4


def test_a_twin_is_left_out_of_its_trials_mean():
    up = [_bump(600, 250, 40.0), _bump(600, 250, 40.0) * 2.0]
    ct = _task([_bump(600, 250, 40.0)], [200.0], up, [200.0, 200.0], twin=[101])
    # with the twin (index 101, twice the movement) left out, the mean is the first record
    assert np.abs(residual_jerks(ct).perturbed[0]).max() < 1e-12
    ct_all = replace(ct, twin=np.array([-1]))
    assert np.abs(residual_jerks(ct_all).perturbed[0]).max() > 0.4


def test_residual_isolation_needs_unperturbed_trials_that_reach_the_trigger():
    ct = _task([_bump(600, 250, 40.0)], [200.0], [_bump(600, 250, 40.0)], [np.nan])
    with pytest.raises(ValueError, match="two unperturbed dynamic trials that reach"):
        residual_jerk_isolation(ct, None)
    with pytest.raises(ValueError, match="unknown cut-off rule"):
        residual_jerk_isolation(ct, None, cutoff_rule="median")


@pytest.fixture(scope="module")
def twin_session(twin_session_path):
    return read_session(twin_session_path, with_truth=False)


def test_rfji_isolates_the_variational_dynamics_on_the_linear_arm(twin_session):
    result = analyze_session(twin_session, AnalysisConfig(method="rfji"))
    summary = result_summary(result)
    assert summary["method"] == "rfji"
    assert result.dynamic.conditioned.trigger_x2 == pytest.approx(0.40, abs=1e-4)
    assert np.all((result.cutoff_hz > 0.5) & (result.cutoff_hz < 5.0))
    # as good as FJI on this arm (both a few %; GOM is about 40 % on Δx)
    fji = result_summary(analyze_session(twin_session, AnalysisConfig(method="fji")))
    for k in ("x", "u_ext"):
        assert summary["nrmse"][k][0] < 5.0
        assert summary["nrmse"][k][0] < 1.2 * fji["nrmse"][k][0]


@pytest.mark.parametrize("method", ["fji", "rfji", "gom", "erd"])
def test_on_null_trials_the_mean_error_is_near_zero(twin_session, method):
    """Unperturbed reaches with a pseudo-onset: true Δ = 0, so the mean error is the bias.

    FJI, rFJI and GOM are unbiased there (|mean| within 4 standard errors and
    below half the RMS error); ERD holds the onset state while the hand moves,
    so its error on the movement axis is the movement itself: the check fails
    for it, as it must.
    """
    result = analyze_session(twin_session, AnalysisConfig(method=method))
    n_est = samples(result.config.T_est_dynamic, twin_session.sample_rate_hz)
    ne = null_calibration(
        twin_session,
        result.dynamic.conditioned,
        twin_session.apparatus,
        method,
        result.cutoff_hz,
        n_est,
    )
    assert ne.n_trials == 60
    unbiased = all(
        np.all(np.abs(ne.bias[k]) <= 4 * ne.bias_se[k] + 1e-12)
        and np.all(np.abs(ne.bias[k]) < 0.5 * ne.rms[k])
        for k in ("x", "xd", "xdd", "u_ext")
    )
    assert unbiased == (method != "erd")
    # the error band has the window's length and is finite
    assert ne.rms_t["x"].shape == (n_est, 2) and np.all(np.isfinite(ne.rms_t["x"]))


def test_the_max_cutoff_rule_takes_the_larger_of_residual_and_raw(twin_session):
    from hapticlab.analysis.conditioning import condition_task
    from hapticlab.analysis.spectra import jerk_spectra

    ct = condition_task(twin_session, "dynamic", 0.115)
    residual = residual_jerk_isolation(ct, twin_session.apparatus)
    both = residual_jerk_isolation(ct, twin_session.apparatus, cutoff_rule="max")
    raw = jerk_spectra(ct.up_jerk, ct.jerk, ct.dt).cutoff_hz
    np.testing.assert_allclose(both.cutoff_hz, np.maximum(residual.cutoff_hz, raw))
    assert both.method == "rfji_max" and residual.method == "rfji"
