"""The command line: analyze, simulate, demo; bad input exits with status 2."""

import json
import shutil
import subprocess
import sys

import h5py
import numpy as np
import pytest

from hapticlab.cli import main


def run(*args):
    return subprocess.run(
        [sys.executable, "-m", "hapticlab.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=600,
    )


@pytest.mark.slow
def test_analyze_prints_table_and_writes_json(twin_session_path, tmp_path, capsys):
    out = tmp_path / "r.json"
    argv = ["analyze", str(twin_session_path), "--json", str(out)]
    assert main([*argv, "--bootstrap-isolation", "fixed"]) == 0  # rerun: test_reisolation.py
    text = capsys.readouterr().out
    assert "pi1" in text and "K22" in text and "NAE %" in text and "cut-offs" in text
    data = json.loads(out.read_text())
    assert len(data["pi"]) == 3 and len(data["cutoff_hz"]) == 2
    for key in ("D_q", "K_q", "D_q_sd", "K_q_sd"):
        assert np.asarray(data[key]).shape == (2, 2)
    assert data["n_windows"] == 41


@pytest.mark.slow
def test_analyze_several_files_gives_table_3(twin_session_path, tmp_path, capsys):
    other = tmp_path / "copy.h5"
    shutil.copy(twin_session_path, other)
    out = tmp_path / "g.json"
    assert (
        main(
            ["analyze", str(twin_session_path), str(other), "--method", "gom", "--json", str(out)]
            + ["--bootstrap-isolation", "fixed"]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "Mean" in text and "between SD" in text
    data = json.loads(out.read_text())
    assert len(data["participants"]) == 2 and "K11" in data["mean"]


@pytest.mark.slow
def test_corrupt_file_exits_2_naming_trial_and_dataset(twin_session_path, tmp_path):
    bad = tmp_path / "bad.h5"
    shutil.copy(twin_session_path, bad)
    with h5py.File(bad, "a") as f:
        x = f["dynamic/trials/0004/x"][()]
        x[100, 1] = np.nan
        del f["dynamic/trials/0004/x"]
        f["dynamic/trials/0004/x"] = x
    r = run("analyze", bad)
    assert r.returncode == 2
    assert "/dynamic/trials/0004" in r.stderr and "'x'" in r.stderr and "sample 100" in r.stderr
    assert "Traceback" not in r.stderr


def test_missing_file_and_unknown_method(tmp_path):
    r = run("analyze", tmp_path / "nope.h5")
    assert r.returncode == 2 and "file not found" in r.stderr and "Traceback" not in r.stderr
    r = run("analyze", tmp_path / "nope.h5", "--method", "magic")
    assert r.returncode == 2


@pytest.mark.slow
def test_too_short_record_is_a_clear_error(twin_session_path, tmp_path):
    bad = tmp_path / "short.h5"
    shutil.copy(twin_session_path, bad)
    with h5py.File(bad, "a") as f:
        g = f["dynamic/trials/0000"]
        onset = int(g.attrs["onset"])
        for name in ("x", "f_sensor", "u_pert"):
            data = g[name][: onset + 100]
            del g[name]
            g[name] = data
        del g["truth"]
    r = run("analyze", bad)
    assert r.returncode == 2 and "/dynamic/trials/0000" in r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.slow
def test_simulate_and_demo(tmp_path):
    r = run("simulate", tmp_path / "s.h5", "--design", "experiment", "--seed", "2")
    assert r.returncode == 0, r.stderr
    r = run("simulate", tmp_path / "s.h5")
    assert r.returncode == 2 and "--overwrite" in r.stderr
    r = run("simulate", tmp_path / "n.h5", "--arm", "neuromechanical", "--design", "experiment")
    assert r.returncode == 0, r.stderr
    r = run("demo", "--out", tmp_path / "demo", "--methods", "fji,twin")
    assert r.returncode == 0, r.stderr
    assert "truth" in r.stdout and "fji" in r.stdout and "NRMSE" in r.stdout
    assert (tmp_path / "demo" / "report_fji" / "summary.md").exists()


def test_help_and_version_import_no_analysis_hdf5_or_plotting():
    code = (
        "import sys, hapticlab.cli as cli\n"
        "try:\n"
        "    cli.main(['--help'])\n"
        "except SystemExit:\n"
        "    pass\n"
        "heavy = ('scipy', 'h5py', 'matplotlib')\n"
        "print(sorted(m for m in sys.modules\n"
        "             if m.split('.')[0] in heavy\n"
        "             or m.startswith('hapticlab.analysis.')\n"
        "             and m != 'hapticlab.analysis.choices'))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[]"
    r = run("--version")
    assert r.returncode == 0 and r.stdout.startswith("hapticlab ")


def test_help_texts_of_run_simulate_and_demo(capsys):
    import pytest

    for command in ("run", "simulate", "demo"):
        with pytest.raises(SystemExit):
            main([command, "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "participant identifier (required for a new session)" in text
    assert "(default: the current folder)" in text and "--file FILE.h5" in text
    assert "replace OUT.h5 if it exists" in text
    assert "seed of the simulation" in text and "twins (default)" in text
    assert "comma-separated isolation methods to compare" in text
    assert "participant identifier stored in the file (default SIM01)" in text


def test_demo_with_an_unknown_method_is_one_line(capsys):
    assert main(["demo", "--methods", "fji,magic"]) == 2
    err = capsys.readouterr().err
    assert err.strip() == (
        "hapticlab: error: --methods: unknown isolation method 'magic'; "
        "allowed: 'fji', 'rfji', 'afji', 'mfji', 'gom', 'erd', 'twin', 'jfit'"
    )


def test_python_dash_m_hapticlab_is_the_command():
    done = subprocess.run(
        [sys.executable, "-m", "hapticlab", "--version"], capture_output=True, text=True
    )
    assert done.returncode == 0 and done.stdout.startswith("hapticlab ")
