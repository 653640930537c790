"""Simulated sessions follow the paper's designs and format v1."""

import numpy as np
import pytest

from hapticlab.design import perturbation_angles
from hapticlab.session import read_session
from hapticlab.session.quantise import POSITION_STEP
from hapticlab.sim.session import SimulationConfig, simulate_session


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    path = tmp_path_factory.mktemp("sim") / "experiment.h5"
    simulate_session(path, SimulationConfig(seed=3, design="experiment"))
    return read_session(path, with_truth=False)


def test_experiment_design(experiment):
    s = experiment
    assert len(s.static) == 100 and all(t.perturbed for t in s.static)
    assert len(s.dynamic) == 180
    angles = np.sort(perturbation_angles())
    for block in range(3):
        trials = [t for t in s.dynamic if t.block == block]
        pert = [t for t in trials if t.perturbed]
        assert len(trials) == 60 and len(pert) == 20
        np.testing.assert_allclose(np.sort([t.angle for t in pert]), angles)
    # each posture holds each angle once, in a random order
    postures = {tuple(np.round(t.posture, 6)) for t in s.static}
    assert len(postures) == 5
    waits = np.array([t.onset for t in s.static]) / s.sample_rate_hz
    assert waits.min() >= 1.0 and waits.max() <= 3.0
    assert all(t.twin is None for t in s.dynamic)


def test_twin_design_and_determinism(tmp_path):
    cfg = SimulationConfig(seed=7, dynamic_repeats=1, static_task=False)
    a = read_session(simulate_session(tmp_path / "a.h5", cfg))
    b = read_session(simulate_session(tmp_path / "b.h5", cfg))
    assert len(a.dynamic) == 40
    for ta, tb in zip(a.dynamic, b.dynamic, strict=True):
        np.testing.assert_array_equal(ta.x, tb.x)
    for t in a.dynamic:
        if t.perturbed:
            twin = a.trial("dynamic", t.twin)
            assert not twin.perturbed
            np.testing.assert_array_equal(t.x[: t.onset], twin.x[: t.onset])
            assert t.K_q_truth.shape == (t.n_samples, 2, 2)
    np.testing.assert_allclose(a.pi_truth, [0.1945, 0.0737, 0.0838], atol=6e-5)


def test_encoder_quantisation(experiment):
    # the 1 um encoder counts, stored at the file's position step (D65), stay recoverable
    x = experiment.dynamic[0].x
    np.testing.assert_allclose(x * 1e6, np.round(x * 1e6), atol=1e6 * POSITION_STEP / 2)
    assert 1e6 * POSITION_STEP / 2 < 1e-3
