"""Adaptive FJI (afji): FJI unless the session's null trials show it leaking the movement."""

import numpy as np
import pytest

from hapticlab.analysis.adaptive import LEAKAGE_Z
from hapticlab.analysis.pipeline import AnalysisConfig, analyze_session
from hapticlab.analysis.summary import result_summary
from hapticlab.session import read_session
from hapticlab.sim.session import SimulationConfig, simulate_session


@pytest.fixture(scope="module")
def twin_session(twin_session_path):
    return read_session(twin_session_path, with_truth=False)


@pytest.fixture(scope="module")
def fast_session(tmp_path_factory):
    """The linear arm's twin design with 1 s reaches (Table 1B's T_mov = 1 s), seed 0."""
    path = tmp_path_factory.mktemp("fast") / "tmov1.h5"
    simulate_session(path, SimulationConfig(seed=0, T_mov=1.0))
    return read_session(path, with_truth=False)


def test_without_leakage_afji_is_fji(twin_session):
    afji = analyze_session(twin_session, AnalysisConfig(method="afji"))
    fji = analyze_session(twin_session, AnalysisConfig(method="fji"))
    details = afji.dynamic.isolation.details
    assert max(details["leakage_z"]) < LEAKAGE_Z and details["residual_axes"] == [False, False]
    np.testing.assert_array_equal(
        afji.dynamic.isolation.unperturbed.x, fji.dynamic.isolation.unperturbed.x
    )
    np.testing.assert_array_equal(afji.cutoff_hz, fji.cutoff_hz)
    assert result_summary(afji)["isolation"]["residual_axes"] == [False, False]


def test_fast_reaches_switch_the_movement_axis_to_residual_fji(fast_session):
    """At T_mov = 1 s the movement's jerk passes FJI's x2 high-pass: null trials show a mean
    error of many standard errors on x2, afji takes residual FJI there and halves the error."""
    results = {m: analyze_session(fast_session, AnalysisConfig(method=m)) for m in ("fji", "afji")}
    details = results["afji"].dynamic.isolation.details
    assert details["residual_axes"] == [False, True]
    assert details["leakage_z"][1] > 2 * LEAKAGE_Z
    nrmse = {m: result_summary(r)["nrmse"] for m, r in results.items()}
    for k in ("x", "u_ext"):
        assert nrmse["afji"][k][0] < 0.7 * nrmse["fji"][k][0]
    # the x1 axis keeps FJI's cut-off; x2 gets the lower residual one
    assert results["afji"].cutoff_hz[0] == results["fji"].cutoff_hz[0]
    assert results["afji"].cutoff_hz[1] < results["fji"].cutoff_hz[1]


def test_afji_takes_no_fixed_cutoffs(twin_session):
    with pytest.raises(ValueError, match="chooses its cut-offs"):
        analyze_session(twin_session, AnalysisConfig(method="afji", cutoff_hz=np.array([2.0, 2.0])))
