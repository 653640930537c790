"""A valid session never stops the analysis: each fallback is taken, named and tested.

Each case is built from the simulated twin session by editing it in memory as a
lab's file could be (a reach along x1, short unperturbed records, perturbed records
that do not differ from the unperturbed ones, zero static forces); before the
fallbacks each of them stopped the analysis or returned an absurd value silently.
"""

import dataclasses

import numpy as np
import pytest

from hapticlab.analysis import model_corrected
from hapticlab.analysis.pipeline import AnalysisConfig, analyze_session
from hapticlab.analysis.spectra import MOVEMENT_FRACTION, jerk_spectra, movement_cutoff
from hapticlab.analysis.summary import result_summary
from hapticlab.cli import format_single
from hapticlab.session import read_session


@pytest.fixture(scope="module")
def session(twin_session_path):
    return read_session(twin_session_path, with_truth=False)


def codes(result):
    return [w.code for w in result.warnings]


def without_twins(session):
    return dataclasses.replace(
        session, dynamic=[dataclasses.replace(t, twin=None) for t in session.dynamic]
    )


ROTATION = np.array([[0.0, 1.0], [-1.0, 0.0]])
"""x1' = x2, x2' = -x1: the forward reach becomes a left-to-right one along x1."""


def rotated(session):
    """The same arm and data turned by -90 degrees about the origin: a lateral reach.

    A rotation of the whole set-up (shoulder included) leaves the joint-space
    dynamics unchanged, so pi, D and K are the same as the original session's.
    """

    def turn(t):
        extra = {} if t.posture is None else {"posture": ROTATION @ t.posture}
        return dataclasses.replace(
            t,
            x=t.x @ ROTATION.T,
            f_sensor=t.f_sensor @ ROTATION.T,
            u_pert=t.u_pert @ ROTATION.T,
            **extra,
        )

    return dataclasses.replace(
        session,
        static=[turn(t) for t in session.static],
        dynamic=[turn(t) for t in session.dynamic],
        arm=dataclasses.replace(session.arm, shoulder=ROTATION @ session.arm.shoulder),
    )


def test_lateral_reach_reads_the_trigger_on_the_axis_that_moves(session):
    """A left-to-right reach hardly moves x2: afji's null trials are taken at x1's crossing,
    so they are the original session's null trials, axes swapped."""
    ref = analyze_session(session, AnalysisConfig(method="afji"))
    lat = analyze_session(rotated(session), AnalysisConfig(method="afji"))
    assert lat.dynamic.conditioned.trigger_axis == 0
    assert "trigger_axis" in codes(lat) and "trigger_axis" not in codes(ref)
    z_ref = ref.dynamic.isolation.details["leakage_z"]
    z_lat = lat.dynamic.isolation.details["leakage_z"]
    np.testing.assert_allclose(z_lat, z_ref[::-1], rtol=1e-6)
    np.testing.assert_allclose(lat.cutoff_hz, ref.cutoff_hz[::-1], rtol=1e-9)
    np.testing.assert_allclose(lat.pi, ref.pi, rtol=1e-6)
    np.testing.assert_allclose(lat.K_q, ref.K_q, rtol=1e-5)


def shortened(session, n_short):
    """The first ``n_short`` unperturbed reaches end 20 samples after the trigger crossing."""
    level = 0.40 + session.arm.shoulder[1]
    out, done = [], 0
    for t in without_twins(session).dynamic:
        if not t.perturbed and done < n_short:
            k = int(np.flatnonzero(t.x[:, 1] >= level)[0]) + 20
            t = dataclasses.replace(t, x=t.x[:k], f_sensor=t.f_sensor[:k], u_pert=t.u_pert[:k])
            done += 1
        out.append(t)
    return dataclasses.replace(session, dynamic=out)


def test_short_null_trials_are_left_out_and_too_few_give_plain_fji(session):
    """Before: "null trial ... is too short for the estimation window" stopped afji."""
    some = analyze_session(shortened(session, 3), AnalysisConfig(method="afji"))
    assert "null_trials_dropped" in codes(some)
    assert (
        "3 unperturbed trial(s)" in some.warnings[codes(some).index("null_trials_dropped")].message
    )
    n_up = sum(not t.perturbed for t in session.dynamic)
    short = shortened(session, n_up - 1)
    afji = analyze_session(short, AnalysisConfig(method="afji"))
    fji = analyze_session(short, AnalysisConfig(method="fji"))
    assert "afji_plain_fji" in codes(afji)
    np.testing.assert_array_equal(afji.K_q, fji.K_q)


def test_no_esd_crossing_falls_back_to_the_movement_spectrum(session):
    """Perturbed records equal to their twins: psi_FB = 0 never exceeds psi_UP (before:
    "feedback ESD never exceeds the unperturbed ESD")."""
    by_index = {t.index: t for t in session.dynamic}
    flat = [
        dataclasses.replace(t, x=by_index[t.twin].x.copy()) if t.perturbed else t
        for t in session.dynamic
    ]
    result = analyze_session(dataclasses.replace(session, dynamic=flat))
    assert "cutoff_fallback" in codes(result)
    spectra = result.dynamic.isolation.spectra
    assert spectra.fallback.all()
    expected = movement_cutoff(spectra.freqs, spectra.psi_up)
    np.testing.assert_allclose(result.cutoff_hz, expected)
    summary = result_summary(result)
    assert any(w["code"] == "cutoff_fallback" for w in summary["warnings"])


def test_movement_cutoff_and_one_axis_without_crossing():
    f = np.linspace(0.0, 20.0, 201)
    movement = np.exp(-(((f - 0.6) / 0.5) ** 2)) + 1e-3
    psi_up = np.stack([0.01 * movement, movement], axis=1)
    fc = movement_cutoff(f, psi_up)
    y = psi_up.sum(axis=1)
    assert y[f == fc][0] < MOVEMENT_FRACTION * y.max() <= y[f < fc][-1]
    # x1 has a crossing (feedback at 8 Hz), x2 none (the same records perturbed and not):
    # x2 takes x1's cut-off
    rng = np.random.default_rng(0)
    n = 4000
    noise = [rng.standard_normal(n) * np.hanning(n) for _ in range(4)]
    feedback = np.sin(2 * np.pi * 8.0 * np.arange(n) / 1000.0) * np.hanning(n)
    jerk_up = [np.stack([np.zeros(n), e], axis=1) for e in noise]
    jerk_p = [np.stack([feedback, e], axis=1) for e in noise]
    sp = jerk_spectra(jerk_up, jerk_p, 1e-3)
    assert sp.fallback.tolist() == [False, True]
    assert sp.cutoff_hz[1] == sp.cutoff_hz[0]


def test_mfji_that_leaves_the_reach_falls_back_to_afji(session, monkeypatch):
    """Before: "endpoint out of reach of the arm (eq 22 has no solution)" stopped mfji."""
    real = model_corrected.corrected_isolation

    def diverging(ct, base, current, *args):
        iso = real(ct, base, current, *args)
        iso.unperturbed.x[:, -1] *= 10.0  # the corrected movement leaves the arm's reach
        return iso

    monkeypatch.setattr(model_corrected, "corrected_isolation", diverging)
    mfji = analyze_session(session, AnalysisConfig(method="mfji"))
    afji = analyze_session(session, AnalysisConfig(method="afji"))
    assert "mfji_fallback" in codes(mfji)
    message = mfji.warnings[codes(mfji).index("mfji_fallback")].message
    assert "out of reach" in message and "iteration 1" in message
    assert mfji.dynamic.isolation.details["model_fallback"] is True
    np.testing.assert_allclose(mfji.K_q, afji.K_q, rtol=1e-6)  # same estimate


def test_mfji_without_convergence_falls_back_and_says_so(session, monkeypatch):
    """Before: model_converged false after 6 iterations, K off, no warning."""
    monkeypatch.setattr(model_corrected, "converged", lambda *a, **k: False)
    mfji = analyze_session(session, AnalysisConfig(method="mfji"))
    assert "mfji_fallback" in codes(mfji)
    assert mfji.dynamic.isolation.details["model_converged"] is False
    assert "had not settled after 6 iterations" in mfji.warnings[0].message


def test_zero_static_forces_flag_the_negative_inertia(session):
    """Issue 23: all-zero static force records printed pi1 = -0.021 with exit 0, silently."""
    zero = dataclasses.replace(
        session,
        static=[dataclasses.replace(t, f_sensor=np.zeros_like(t.f_sensor)) for t in session.static],
    )
    result = analyze_session(zero)
    assert result.pi[0] < 0
    assert {"pi_sign", "inertia_not_pd"} <= set(codes(result))
    text = format_single(result_summary(result))
    assert "\nwarnings:\n" in text and "[pi_sign]" in text


def test_a_plain_session_has_no_warning_and_pi_truth_alone_is_shown(session):
    """A simulated rig's file holds the true pi but no D, K along the trials: the table
    shows pi's truth and NAE, and '-' for D and K."""
    result = analyze_session(dataclasses.replace(session, path=""), AnalysisConfig(method="mfji"))
    assert result.warnings == []
    summary = result_summary(result)
    assert summary["warnings"] == [] and summary["truth"]["D_q"] is None
    text = format_single(summary)
    assert "warnings:" not in text and "true pi only" in text
    pi1 = next(line for line in text.splitlines() if line.startswith("pi1"))
    assert "0.1945" in pi1
