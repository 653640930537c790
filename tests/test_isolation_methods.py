"""Isolation methods as registered strategies; AnalysisConfig checked on construction."""

import dataclasses
import json
import subprocess
import sys
from importlib.metadata import EntryPoint

import numpy as np
import pytest

import hapticlab.registry
from hapticlab.analysis.choices import ISOLATION_METHODS, method_info
from hapticlab.analysis.conditioning import condition_task
from hapticlab.analysis.isolation import IsolationContext, isolate, isolate_gom
from hapticlab.analysis.null_trials import null_calibration
from hapticlab.analysis.pipeline import AnalysisConfig, analyze_session, samples
from hapticlab.cli import build_parser, main
from hapticlab.registry import UnknownChoiceError
from hapticlab.validation.report import new_methods, part_methods

BUILTIN = ("fji", "rfji", "afji", "mfji", "gom", "erd", "twin", "jfit")


@pytest.fixture(scope="module")
def session(twin_session_path):
    from hapticlab.session import read_session

    return read_session(twin_session_path, with_truth=False)


@pytest.fixture(scope="module")
def dynamic(session):
    return condition_task(session, "dynamic", 0.115)


@pytest.mark.parametrize(
    ("field", "value", "allowed"),
    [
        ("method", "fjj", "'fji', 'rfji', 'afji', 'mfji', 'gom', 'erd', 'twin', 'jfit'"),
        ("static_reference", "twinn", "'onset', 'twin'"),
        ("solver", "x", "'nlls', 'closed_form'"),
        ("external_force", "torque", "'admittance', 'sensor'"),
    ],
)
def test_an_unknown_choice_is_an_error_listing_the_allowed_ones(field, value, allowed):
    with pytest.raises(UnknownChoiceError, match=f"unknown .*'{value}'; allowed: {allowed}$"):
        AnalysisConfig(**{field: value})


@pytest.mark.parametrize(
    "bad",
    [
        {"T_est_dynamic": 0.0},
        {"T_est_static": -0.4},
        {"T_est_dynamic": float("nan")},
        {"T_est_static": "0.4"},
        {"window_trials": 0},
        {"window_trials": 2.5},
        {"keep_s": -1.0},
        {"static_drift_order": -1},
        {"static_drift_after_s": -0.1},
        {"cutoff_hz": [2.0]},
        {"cutoff_hz": [2.0, -1.0]},
        {"method": "afji", "cutoff_hz": [2.0, 2.0]},
    ],
)
def test_numbers_out_of_range_are_errors(bad):
    with pytest.raises(ValueError):
        AnalysisConfig(**bad)


def test_config_is_frozen_and_replace_checks_again():
    cfg = AnalysisConfig(method="gom", cutoff_hz=[2, 3], T_est_dynamic=1)
    assert cfg.T_est_dynamic == 1.0 and isinstance(cfg.T_est_dynamic, float)
    assert cfg.cutoff_hz.dtype == float and not cfg.cutoff_hz.flags.writeable
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.method = "fji"
    assert dataclasses.replace(cfg, method="erd").method == "erd"
    with pytest.raises(UnknownChoiceError):
        dataclasses.replace(cfg, solver="lm")


def test_the_registry_is_known_without_numpy_or_the_analysis():
    code = (
        "import sys\n"
        "from hapticlab.analysis.choices import ISOLATION_METHODS, method_info, methods_help\n"
        "methods_help()\n"
        "print([n for n in ISOLATION_METHODS.names() if method_info(n).refines_with_estimate])\n"
        "heavy = ('numpy', 'scipy')\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in heavy\n"
        "             or m.startswith('hapticlab.analysis.') and not m.endswith('.choices')))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines() == ["['mfji', 'jfit']", "[]"]


def test_every_builtin_method_loads_and_declares_known_needs():
    assert ISOLATION_METHODS.names()[: len(BUILTIN)] == BUILTIN
    for name in BUILTIN:
        assert callable(ISOLATION_METHODS.load(name))
        info = method_info(name)
        assert info.fixed_cutoffs <= info.highpass
    assert [m for m in BUILTIN if method_info(m).needs_null_trials] == ["afji", "mfji", "jfit"]
    assert [m for m in BUILTIN if method_info(m).needs_twins] == ["twin"]


def test_metadata_the_registry_does_not_know_is_an_error():
    ISOLATION_METHODS.add("typo", isolate_gom, needs_twin=True)
    try:
        with pytest.raises(ValueError, match="unknown metadata \\['needs_twin'\\]"):
            method_info("typo")
    finally:
        ISOLATION_METHODS.remove("typo")


def test_isolate_checks_the_context_against_the_needs(session, dynamic):
    bare = IsolationContext(session.apparatus)
    with pytest.raises(ValueError, match="afji needs the session"):
        isolate(dynamic, "afji", bare)
    with pytest.raises(ValueError, match="afji chooses its cut-offs; .* fji, rfji, mfji"):
        isolate(dynamic, "afji", IsolationContext(session.apparatus, np.array([2.0, 2.0])))
    with pytest.raises(UnknownChoiceError, match="allowed: 'fji'"):
        isolate(dynamic, "fjj", bare)


def test_null_calibration_refuses_methods_that_use_null_trials(session, dynamic):
    n_est = samples(0.115, session.sample_rate_hz)
    with pytest.raises(ValueError, match="uses null trials itself"):
        null_calibration(session, dynamic, session.apparatus, "afji", None, n_est)
    with pytest.raises(ValueError, match="needs the perturbed trials' cut-offs"):
        null_calibration(session, dynamic, session.apparatus, "rfji", None, n_est)


@pytest.fixture
def lab_method():
    """A method registered at run time: GOM under another name, counting its calls."""
    calls = []

    def half_gom(ct, context):
        calls.append(ct.task)
        return dataclasses.replace(isolate_gom(ct, context), method="lab")

    ISOLATION_METHODS.add("lab", half_gom, label="Lab", origin="hapticlab", help="the lab's own")
    yield calls
    ISOLATION_METHODS.remove("lab")


def test_a_method_added_at_run_time_is_offered_and_run(lab_method, session, twin_session_path):
    parser = build_parser()
    assert parser.parse_args(["analyze", "s.h5", "--method", "lab"]).method == "lab"
    result = analyze_session(session, AnalysisConfig(method="lab"))
    gom = analyze_session(session, AnalysisConfig(method="gom"))
    assert lab_method == ["dynamic"] and result.dynamic.isolation.method == "lab"
    np.testing.assert_array_equal(result.K_q, gom.K_q)
    assert new_methods()[0] == "lab" and "lab" in part_methods("B")


def test_the_command_line_runs_a_method_added_at_run_time(lab_method, twin_session_path, tmp_path):
    out = tmp_path / "lab.json"
    args = ["analyze", str(twin_session_path), "--method", "lab", "--bootstrap", "0"]
    assert main([*args, "--json", str(out)]) == 0
    assert json.loads(out.read_text())["method"] == "lab" and lab_method == ["dynamic"]


def test_a_method_of_the_entry_point_group_is_registered(monkeypatch, session, dynamic):
    group = ISOLATION_METHODS.group
    ep = EntryPoint("lab_ep", "hapticlab.analysis.isolation:isolate_gom", group)
    monkeypatch.setattr(
        hapticlab.registry,
        "plugin_entry_points",
        lambda group: (ep,) if group == ep.group else (),
    )
    assert ISOLATION_METHODS.names() == (*BUILTIN, "lab_ep")
    assert method_info("lab_ep").origin == "lab" and not method_info("lab_ep").highpass
    ours = isolate(dynamic, "lab_ep", IsolationContext(session.apparatus))
    np.testing.assert_array_equal(
        ours.unperturbed.x,
        isolate(dynamic, "gom", IsolationContext(session.apparatus)).unperturbed.x,
    )


def test_report_rows_come_from_the_registry():
    assert part_methods("A") == ["fji", "gom", "erd", "jfit", "mfji", "afji", "rfji"]
    assert part_methods("C") == ["fji", "gom", "jfit", "mfji", "afji", "rfji"]


def test_a_setting_out_of_range_on_the_command_line_is_one_line(capsys, tmp_path):
    assert main(["analyze", str(tmp_path / "s.h5"), "--t-est-dynamic", "-1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "hapticlab: error: T_est_dynamic must be finite and positive, got -1.0"
