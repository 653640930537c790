"""The loop model of ``hapticlab.apparatus.margins``: its margins on loops whose margins
are known in closed form, and what it says of the admittance loop with delays (issue 18)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hapticlab.apparatus import margins as mg
from hapticlab.apparatus.admittance import AdmittanceModel, BandSplitLead

T = 1e-3


def test_gain_margin_of_a_two_period_delay():
    """``L = k z^-2``: the phase is -180 deg at a quarter of the rate, where |L| = k, so
    the gain margin is 1/k; the closed loop ``z^2 + k`` has poles of radius sqrt(k)."""
    k = 0.5
    A = np.array([[0.0, 0.0], [1.0, 0.0]])
    B = np.array([[1.0], [0.0]])
    C = np.array([[0.0, -k]])  # L = -C (zI - A)^-1 B = k z^-2
    m = mg.margins(A, B, C, T)
    assert m.gain_margin == pytest.approx(1 / k, rel=1e-3)
    assert m.gain_margin_hz == pytest.approx(250.0, rel=1e-3)
    assert m.spectral_radius == pytest.approx(math.sqrt(k))
    assert m.phase_margin_deg == math.inf  # |L| < 1 everywhere


def test_phase_margin_of_a_discrete_integrator():
    """``L = c / (z - 1)`` with c = 1: |L| = 1 at w T = pi/3, where the phase is
    -(90 + 30) deg: a phase margin of 60 deg."""
    m = mg.margins(np.array([[1.0]]), np.array([[1.0]]), np.array([[-1.0]]), T, points=20000)
    assert m.phase_margin_deg == pytest.approx(60.0, abs=0.1)
    assert m.phase_margin_hz == pytest.approx(1000.0 / 6, rel=2e-3)
    assert m.stable


def _cohort(bands, setpoint_periods, samples):
    adm = AdmittanceModel(
        np.diag([5.0, 5.0]), np.diag([20.0, 20.0]), T, (0.5 + setpoint_periods) * T
    )
    ctrl = mg.axis_controller(adm, None if bands is None else BandSplitLead(adm, bands))
    plant = mg.AxisPlant.servo()
    return [
        mg.loop_margins(mg.loop_model(plant, arm, ctrl, T, setpoint_periods, samples))
        for arm in mg.COHORT
    ]


def test_the_plain_lead_is_unstable_with_a_quarter_period_old_force_and_the_bands_are_not():
    """What the emulated rig showed (D49): with the drives' one period of setpoint delay,
    the point sample at the SYNC is stable and one 0.25 ms old oscillates at 250-300 Hz;
    the band-split lead keeps margin with it and with two periods of setpoint delay."""
    assert all(m.stable for m in _cohort(None, 1, mg.force_samples(0.0)))
    unstable = [m for m in _cohort(None, 1, mg.force_samples(2.5e-4)) if not m.stable]
    assert unstable and all(250 < m.gain_margin_hz < 320 for m in unstable)
    for periods in (1, 2):
        banded = _cohort((250.0, 12.0), periods, mg.force_samples(2.5e-4))
        assert all(m.stable and m.gain_margin > 1.0 for m in banded)


def test_the_model_renders_eq_26_in_the_band_of_the_experiment():
    """The free handle: X / F_ext within 5 % of 1 / ((M_adm + M_handle) s^2 + D_adm s)."""
    adm = AdmittanceModel(np.diag([5.0, 5.0]), np.diag([20.0, 20.0]), T, 1.5 * T)
    ctrl = mg.axis_controller(adm, BandSplitLead(adm, (250.0, 12.0)))
    free = mg.loop_model(
        mg.AxisPlant.servo(), mg.ArmEndpoint(0.0, 0.0, 0.0), ctrl, T, 1, mg.force_samples(5e-4)
    )
    f = np.array([0.2, 1.0, 5.0])
    ratio = mg.rendered_admittance(free, f) / mg.admittance_response(5.25, 20.0, f)
    assert np.all(np.abs(np.abs(ratio) - 1) < 0.05)
