"""Derivative-anchored reference and residual FJI (issue 7), and the null-trial calibration."""

import numpy as np
import pytest

from hapticlab.analysis import anchored as A
from hapticlab.analysis.conditioning import Kinematics, condition_task
from hapticlab.analysis.isolation import feedback_jerk_isolation, isolate, twin_reference
from hapticlab.analysis.metrics import nrmse
from hapticlab.analysis.pipeline import samples
from hapticlab.session import read_session


def test_trigger_crossing_is_fractional_and_ceil_is_the_onset():
    x2 = 0.39 + 0.004 * np.arange(10)  # crosses 0.40 at 2.5
    c = A.trigger_crossing(x2, 0.40)
    assert c == pytest.approx(2.5)
    assert int(np.ceil(c)) == int(np.nonzero(x2 >= 0.40)[0][0])
    assert np.isnan(A.trigger_crossing(x2, 1.0))


def test_anchor_removes_any_quadratic_difference_exactly():
    rng = np.random.default_rng(0)
    dt, W = 2.5e-4, 500
    t = (np.arange(W) * dt)[None, :, None]
    base = rng.standard_normal((3, W, 2)).cumsum(axis=1) * 1e-4
    c0, c1, c2 = (rng.standard_normal((3, 1, 2)) for _ in range(3))
    ref = Kinematics(base, np.gradient(base, dt, axis=1), np.zeros_like(base), np.zeros_like(base))
    actual = Kinematics(
        ref.x + c0 + c1 * t + c2 * t**2 / 2, ref.xd + c1 + c2 * t, ref.xdd + c2, ref.u_ext
    )
    est = A.anchor(ref, actual, dt, order=2)
    for k in ("x", "xd", "xdd"):
        np.testing.assert_allclose(getattr(est, k), getattr(actual, k), atol=1e-12)
    # position-only anchoring leaves the linear and quadratic terms
    assert np.abs(A.anchor(ref, actual, dt, order=0).x - actual.x).max() > 1e-3


@pytest.fixture(scope="module")
def dynamic(twin_session_path):
    s = read_session(twin_session_path, with_truth=False)
    ct = condition_task(s, "dynamic", 0.115)
    al = A.align_unperturbed(s, ct)
    return s, ct, al, A.perturbed_crossings(s, ct)


def test_alignment_grid_holds_each_trial_at_its_crossing(dynamic):
    s, ct, al, cr = dynamic
    assert np.all((ct.onset - cr >= 0) & (ct.onset - cr < 1))
    # grid sample -rel0 is the crossing: x2 there is the trigger (to the 50 Hz smoothing)
    x2 = al.kin.x[:, -al.rel0, 1]
    np.testing.assert_allclose(x2, 0.40, atol=5e-6)


def test_anchored_state_equals_trial_at_reference_instant(dynamic):
    s, ct, al, cr = dynamic
    est = A.anchored_reference(ct, s.apparatus, al, cr).unperturbed
    for k in ("x", "xd", "xdd"):
        np.testing.assert_allclose(getattr(est, k)[:, 0], getattr(ct.window, k)[:, 0], atol=1e-12)


def test_twin_is_left_out_of_the_mean(dynamic):
    s, ct, al, cr = dynamic
    offset = (ct.onset - ct.lead) - cr
    with_twin = A.mean_reference(al, offset, ct.n_window, None)
    without = A.mean_reference(al, offset, ct.n_window, ct.twin)
    assert np.abs(with_twin.x - without.x).max() > 0


def test_anchored_beats_gom_on_positions(dynamic):
    s, ct, al, cr = dynamic
    sl = slice(ct.lead, ct.lead + samples(0.115, 1 / ct.dt))
    truth, meas = twin_reference(ct).unperturbed[:, sl], ct.window[:, sl]

    def err(iso):
        return nrmse(truth.x - meas.x, iso.unperturbed[:, sl].x - meas.x).mean()

    anc = err(A.anchored_reference(ct, s.apparatus, al, cr))
    gom = err(isolate(ct, "gom", s.apparatus))
    assert anc < 0.25 * gom


def test_residual_fji_not_worse_than_fji(dynamic):
    s, ct, al, cr = dynamic
    sl = slice(ct.lead, ct.lead + samples(0.115, 1 / ct.dt))
    truth, meas = twin_reference(ct).unperturbed[:, sl], ct.window[:, sl]
    iso, _ = A.residual_jerk_isolation(ct, s.apparatus, A.residual_jerks(ct, al, cr))
    fji = isolate(ct, "fji", s.apparatus)
    for k in ("x", "u_ext"):
        e_r = nrmse(getattr(truth, k) - getattr(meas, k), getattr(iso.unperturbed[:, sl], k) - getattr(meas, k))
        e_f = nrmse(getattr(truth, k) - getattr(meas, k), getattr(fji.unperturbed[:, sl], k) - getattr(meas, k))
        assert e_r.mean() <= 1.1 * e_f.mean()


def test_null_trials_have_mean_error_near_zero(dynamic):
    """On unperturbed trials with a pseudo-onset every method's mean error is ~0 (|bias| < 4 SE)
    and small against the perturbation response."""
    s, ct, al, cr = dynamic
    null = A.null_task(s, ct, al)
    n_est = samples(0.115, 1 / ct.dt)
    fji_cut = isolate(ct, "fji", s.apparatus).cutoff_hz
    sig = np.sqrt(((twin_reference(ct).unperturbed.x - ct.window.x)[:, ct.lead :] ** 2).mean((0, 1)))
    for iso in (
        A.anchored_reference(null, s.apparatus, al, al.crossing),
        feedback_jerk_isolation(null, s.apparatus, fji_cut),
    ):
        e = A.null_errors(null, iso, n_est)["x"]
        assert np.all(np.abs(e["bias"]) < 4 * e["bias_se"] + 1e-7)
        assert np.all(e["rms"] < 0.15 * sig)
