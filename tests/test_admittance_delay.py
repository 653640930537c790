"""The admittance rendered with the delays of real hardware (issue 18): the simulated rig
at 1 kHz with the force 0.5 ms late and the stages a period late, the band-split lead."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from hapticlab.apparatus.manipulandum import manipulandum_from_rig
from hapticlab.apparatus.margins import sine_amplitudes
from hapticlab.control.loop import ControlLoop
from hapticlab.rig import DEFAULT_RIG, Rig


def test_the_rendered_admittance_is_eq_26_within_5_percent_with_delays():
    """A multisine force (1, 2, 5 Hz) on the free handle, held over each period (half a
    period late on average): the magnitude of X / F within 5 % of eq 25-26's
    ``1 / ((M_adm + M_handle) s^2 + D_adm s)``, and M fitted per frequency
    (``F / X = -w^2 M + j w D``, less the handle's mass) within 5 % of M_adm = 5 kg, at
    1 and 2 Hz; at 5 Hz 8 % (the band-split lead's limit: its increment lags by the
    12 Hz band's delay, docs/control-loop.md, "Delays"). D is within 5 % at 1 Hz."""
    spec = yaml.safe_load(DEFAULT_RIG.read_text())
    spec["rate_hz"] = 1000
    spec["simulation"].update(participant="none")
    spec["apparatus"]["lead_bands_hz"] = [250.0, 12.0]
    spec["devices"]["force"]["options"].update(rate_hz=1000, latency_s=0.0005)
    for name in ("stage_x1", "stage_x2"):
        spec["devices"][name]["options"]["setpoint_delay_periods"] = 1
    freqs, fs, settle, window = np.array([1.0, 2.0, 5.0]), 1000, 1000, 2000
    xs = np.zeros((settle + window, 2))
    fe = np.zeros(settle + window)
    with Rig.from_text(yaml.safe_dump(spec), "rig.yaml") as rig:
        rig.bring_up()
        m = manipulandum_from_rig(rig)
        assert m.setpoint_delay_s == pytest.approx(1e-3)
        m.tare()
        m.enable()
        m.start_admittance()

        def step(k: int, t: float) -> bool:
            fe[k] = np.sum(0.5 * np.sin(2 * np.pi * freqs * k / fs))
            rig.world.set_external_force((fe[k], fe[k]))
            m.step(k, t)
            xs[k] = m.x
            return k + 1 < settle + window

        ControlLoop(rig.clock, fs).run(step)
        assert m.trip is None
    X = sine_amplitudes(xs[settle:], fs, freqs)
    F = sine_amplitudes(fe[settle:], fs, freqs)
    w = 2 * np.pi * freqs
    ideal = 1.0 / np.abs(-5.25 * w**2 + 20j * w)
    for axis in (0, 1):
        inv = F * np.exp(-0.5j * w / fs) / X[:, axis]
        # measured (x1): |X/F| +0.6 / +1.8 / +6.3 %, M -1.2 / -1.7 / -6.0 %, D -1 / -4 / -23 %
        assert np.allclose(1.0 / np.abs(inv), ideal, rtol=[0.05, 0.05, 0.08])
        assert np.allclose(-inv.real / w**2 - 0.25, 5.0, rtol=[0.05, 0.05, 0.08])
        assert inv.imag[0] / w[0] == pytest.approx(20.0, rel=0.05)
