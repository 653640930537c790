"""Tests of the analysis report (figures, summary.md, summary.json)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from hapticlab.analysis.pipeline import AnalysisConfig, analyze_session
from hapticlab.analysis.report import _has_spectra, write_report
from hapticlab.analysis.spectra import JerkSpectra
from hapticlab.analysis.summary import json_safe
from hapticlab.session import read_session
from hapticlab.sim.session import SimulationConfig, simulate_session

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
FIGURES = ("variational.png", "ellipses.png", "t_est_sweep.png")


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """Simulated session with twins and truth, 20 perturbed reaches."""
    path = tmp_path_factory.mktemp("session") / "sim.h5"
    simulate_session(path, SimulationConfig(seed=0, dynamic_repeats=1), overwrite=True)
    return read_session(path)


def _report(session, tmp_path_factory, method):
    result = analyze_session(session, AnalysisConfig(method=method, window_trials=10))
    out = tmp_path_factory.mktemp(f"report_{method}") / "nested" / "dir"
    return result, out, write_report(result, out, n_boot=20)  # re-isolating, a few


@pytest.fixture(scope="module")
def fji_report(session, tmp_path_factory):
    return _report(session, tmp_path_factory, "fji")


@pytest.fixture(scope="module")
def gom_report(session, tmp_path_factory):
    return _report(session, tmp_path_factory, "gom")


def _assert_png(path):
    assert path.is_file(), path
    data = path.read_bytes()
    assert len(data) > 1000, path
    assert data[:8] == PNG_SIGNATURE, path


def _load_json(path):
    def no_nan(token):
        raise AssertionError(f"{path} contains {token}")

    return json.loads(path.read_text(), parse_constant=no_nan)


def test_fji_report_writes_all_files(fji_report):
    result, out, md = fji_report
    assert md == out / "summary.md"
    assert md.stat().st_size > 0
    for name in ("esd.png", *FIGURES):
        _assert_png(out / name)
    data = _load_json(out / "summary.json")
    assert data["method"] == "fji"
    np.testing.assert_allclose(data["pi"], result.pi)
    assert "truth" in data and "nrmse" in data


def test_summary_md_has_estimates_truth_and_links(fji_report):
    result, out, md = fji_report
    text = md.read_text(encoding="utf-8")
    assert result.session.participant_id in text
    assert "fji" in text.splitlines()[0]
    for value in result.pi:
        assert f"{value:.4f}" in text
    for value in result.session.pi_truth:
        assert f"{value:.4f}" in text
    assert "truth" in text and "NAE (%)" in text
    assert "NRMSE" in text
    assert "AIC" in text and "BIC" in text and "RSS" in text
    assert f"{result.cutoff_hz[0]:.2f}" in text
    assert "115 ms" in text and "400 ms" in text and "10 trials" in text
    for name in ("esd.png", *FIGURES):
        assert f"]({name})" in text
    assert "How to read this" in text
    assert "re-run the isolation of the unperturbed movement on every resample" in text
    assert _load_json(out / "summary.json")["bootstrap"]["isolation"] == "rerun"


def test_report_without_spectra(gom_report):
    result, out, md = gom_report
    assert result.dynamic.isolation.spectra is None
    assert not (out / "esd.png").exists()
    for name in FIGURES:
        _assert_png(out / name)
    text = md.read_text(encoding="utf-8")
    assert "esd.png" not in text
    assert "gom" in text.splitlines()[0]
    data = _load_json(out / "summary.json")
    assert data["cutoff_hz"] == [None, None]


def test_empty_spectra_are_not_plotted():
    empty = JerkSpectra(np.empty(0), np.empty((0, 2)), np.empty((0, 2)), np.array([2.0, 2.0]))
    assert not _has_spectra(None)
    assert not _has_spectra(empty)


def test_non_finite_values_become_null():
    tree = {"a": [1.0, math.nan, np.float64(np.inf)], "b": {"c": np.int64(3), "d": "x"}}
    clean = json_safe(tree)
    assert clean == {"a": [1.0, None, None], "b": {"c": 3, "d": "x"}}
    json.dumps(clean, allow_nan=False)


def test_titles_spreads_and_warnings_read_sensibly():
    """No "-0.000" in titles, "n/a" for a zero or undefined spread, a Warnings section."""
    from hapticlab.analysis.report import _coord, _mean_sd, _spread, warnings_markdown

    assert _coord(-0.0004) == "0.000" and _coord(0.40049) == "0.400"
    assert _spread(0.0, ".2f") == "n/a" and _spread(float("nan"), ".2f") == "n/a"
    assert (
        _mean_sd(1.5, None, ".2f") == "1.50 (n/a)" and _mean_sd(1.5, 0.25, ".2f") == "1.50 (0.25)"
    )
    assert warnings_markdown({"warnings": []}) == []
    text = "\n".join(warnings_markdown({"warnings": [{"code": "pi_sign", "message": "pi1 < 0"}]}))
    assert "## Warnings" in text and "**pi_sign**: pi1 < 0" in text


def test_report_of_a_session_with_warnings_lists_them(session, tmp_path):
    """Zero static forces give a negative inertia: summary.md and summary.json say so."""
    import dataclasses

    zero = dataclasses.replace(
        session,
        static=[dataclasses.replace(t, f_sensor=np.zeros_like(t.f_sensor)) for t in session.static],
    )
    result = analyze_session(zero, AnalysisConfig(window_trials=10))
    md = write_report(result, tmp_path, n_boot=0).read_text()
    assert "## Warnings" in md and "**pi_sign**" in md
    codes = [w["code"] for w in json.loads((tmp_path / "summary.json").read_text())["warnings"]]
    assert "pi_sign" in codes
