"""The validation study: configurations, a short run end to end, resuming, the report."""

import json

import numpy as np
import pytest

from hapticlab.cli import main
from hapticlab.sim.session import SimulationConfig
from hapticlab.validation.configurations import CONFIGURATIONS, select
from hapticlab.validation.paper_values import TABLE_1, TABLE_2A
from hapticlab.validation.study import plan, result_path, run_study
from hapticlab.validation.tables import summarise


def test_configurations_change_what_the_paper_varies():
    base = SimulationConfig()
    c = CONFIGURATIONS["tmov1"].apply(base)
    assert c.T_mov == 1.0 and c.arm.noise_alpha == base.arm.noise_alpha
    c = CONFIGURATIONS["fcn3"].apply(base)
    assert c.arm.noise_cutoff_hz == 3.0 and c.T_mov == 2.0
    c = CONFIGURATIONS["alpha20"].apply(base)
    assert c.arm.noise_alpha == 20.0
    assert [x.name for x in select("all")] == list(CONFIGURATIONS)
    with pytest.raises(ValueError, match="unknown configuration"):
        select("tmov9")


def test_paper_tables_are_complete():
    for method in ("fji", "gom"):
        assert set(TABLE_1[method]) == set(CONFIGURATIONS)
        assert len(TABLE_2A[method]) == 11
    assert TABLE_1["fji"]["original"]["x"] == (1.33, 1.16)


def test_plan_uses_common_random_numbers():
    jobs = plan(["original", "fcn1"], 3, 10, "linear")
    assert [j.seed for j in jobs] == [10, 11, 12, 10, 11, 12]


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    code = main(
        [
            "validate",
            "--runs",
            "2",
            "--config",
            "original",
            "--arm",
            "neuromechanical",
            "--workers",
            "2",
            "--report",
            str(out),
        ]
    )
    assert code == 0
    return out


@pytest.mark.slow  # the study fixture runs a short validation study
def test_short_study_writes_tables_figures_and_report(study):
    report = (study / "report.md").read_text()
    for text in ("Table 1A", "Table 2", "paper", "holds", "FJI, original"):
        assert text in report
    for name in ("figure7_esd.png", "figure8_nrmse_tp.png"):
        assert (study / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    tables = json.loads((study / "tables.json").read_text())
    fji = tables["table1"]["fji"]["original"]
    assert 0.2 < fji["x"][0] < 10.0  # FJI isolates the variational position within a few %
    assert tables["table1"]["erd"]["original"]["x"][0] > 100.0  # ERD fails for reaching
    assert tables["runs"] == {"original": 2}
    assert set(tables["table2b"]) == {"fji", "rfji", "afji", "mfji", "gom"}
    # issue 7: rFJI is compared with min(FJI, GOM) row by row, and the verdict is stated
    assert "rFJI against min(FJI, GOM), row by row" in report
    assert "aFJI against min(FJI, GOM), row by row" in report
    assert "Target met in" in report and "of 1 rows" in report
    row = tables["comparison"]["rfji"]["original"]
    assert set(row) == {"x", "u_ext", "met"}
    assert row["x"]["best"] == "fji"  # FJI beats GOM on Δx by an order of magnitude
    assert row["met"] == all(
        row[s]["new"] <= min(row[s]["fji"], row[s]["gom"]) for s in "x u_ext".split()
    )
    assert "table2_K" in tables["comparison"]["rfji"]
    # without leakage aFJI is FJI: the same NRMSE, so the row is met by equality
    afji = tables["comparison"]["afji"]["original"]
    assert afji["x"]["new"] == pytest.approx(afji["x"]["fji"]) and afji["met"]
    # null trials: FJI and rFJI are unbiased there, GOM by construction
    for m in ("fji", "rfji", "gom"):
        null = tables["null"][m]["original"]
        assert 5e-6 < null["x"]["rms"][0] < 2e-3
        assert max(null["x"]["bias_z"]) < 4.0


@pytest.mark.slow  # the study fixture
def test_finished_runs_are_not_recomputed(study, capsys):
    jobs = plan(["original"], 2, 0, "neuromechanical")
    stamp = [result_path(study, j).stat().st_mtime_ns for j in jobs]
    results = run_study(jobs, study, workers=1)
    assert [result_path(study, j).stat().st_mtime_ns for j in jobs] == stamp
    assert "2 of 2 runs already done" in capsys.readouterr().out
    summary = summarise(results)
    assert summary.cutoff_hz.shape == (2, 2)
    assert np.all((summary.cutoff_hz[0] > 1.0) & (summary.cutoff_hz[0] < 4.0))


def test_bad_configuration_exits_2(tmp_path, capsys):
    assert main(["validate", "--config", "nope", "--report", str(tmp_path)]) == 2
    assert "unknown configuration" in capsys.readouterr().err


def test_row_verdicts_name_the_signals_that_differ():
    from hapticlab.validation.report import _row_verdict

    ref = {"x": (1.0, 0.5), "xd": (2.0, 1.0), "xdd": (0.5, 0.2), "u_ext": (3.0, 1.0)}
    same = {k: (v[0] * 1.5, v[1]) for k, v in ref.items()}
    assert "agrees" in _row_verdict("fji", "original", same, ref)
    worse = dict(same, x=(5.0, 1.0))
    text = _row_verdict("fji", "original", worse, ref)
    assert "differs on Δx (5× the paper's)" in text and "higher" in text and "Why" in text


def test_method_comparison_says_plainly_where_the_target_is_missed():
    from hapticlab.validation.report import method_comparison
    from hapticlab.validation.tables import StudySummary

    def runs(values):
        return {"x": values, "xd": values, "xdd": values, "u_ext": values}

    per_run = {
        "fji": {"original": runs([2.0, 2.2, 2.4]), "tmov1": runs([5.0, 5.0, 5.0])},
        "gom": {"original": runs([30.0, 31.0, 32.0]), "tmov1": runs([6.0, 6.0, 6.0])},
        "rfji": {"original": runs([2.1, 2.3, 2.5]), "tmov1": runs([3.0, 3.1, 2.9])},
    }
    table1 = {
        m: {c: {s: (float(np.mean(v)), 0.1) for s, v in sig.items()} for c, sig in cfgs.items()}
        for m, cfgs in per_run.items()
    }
    summary = StudySummary(
        runs={"original": 3, "tmov1": 3},
        table1=table1,
        table2a={},
        table2b={},
        cutoff_hz=None,
        esd=None,
        nrmse_tp={},
        peak_velocity={},
        table1_runs=per_run,
        k_nae_runs={
            "fji": {"original": [20.0, 22.0, 21.0]},
            "rfji": {"original": [19.0, 20.0, 21.0]},
        },
    )
    lines, verdict = method_comparison(summary, "rfji")
    text = "\n".join(lines)
    assert verdict["tmov1"]["met"] and not verdict["original"]["met"]
    assert "Target met in 1 of 2 rows" in text
    assert "original Δx: rFJI 2.30 % against FJI 2.20 % (paired difference +0.10 ± 0.00 pp" in text
    assert verdict["table2_K"]["met"] and "target met" in text


def test_report_of_one_run_says_why_there_is_no_paired_se_and_draws_figure_9(tmp_path):
    """One run of the original configuration: the paired SE is undefined ("n/a: one run",
    never "(nan)"), Figure 9 shows our point against the paper's curves, and the generated
    text cites no issue numbers."""
    from hapticlab.validation.report import write_study_report
    from hapticlab.validation.tables import StudySummary

    def one(v):
        return {s: [v] for s in ("x", "xd", "xdd", "u_ext")}

    per_run = {"fji": one(2.0), "gom": one(30.0), "afji": one(2.1), "mfji": one(1.9)}
    per_run = {m: {"original": v} for m, v in per_run.items()}
    table1 = {
        m: {c: {s: (v[0], 0.1) for s, v in sig.items()} for c, sig in cfgs.items()}
        for m, cfgs in per_run.items()
    }
    summary = StudySummary(
        runs={"original": 1},
        table1=table1,
        table2a={},
        table2b={},
        cutoff_hz=None,
        esd=None,
        nrmse_tp={},
        peak_velocity={},
        table1_runs=per_run,
        k_nae_runs={"fji": {"original": [20.0]}, "mfji": {"original": [10.0]}},
    )
    report = write_study_report(summary, tmp_path).read_text()
    assert "nan" not in report.lower()
    assert "SE n/a: one run" in report
    assert "issue" not in report.lower()
    assert "figure9_configurations.png" in report
    assert (tmp_path / "figure9_configurations.png").read_bytes()[:4] == b"\x89PNG"
