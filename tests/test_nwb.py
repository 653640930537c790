"""NWB export and read-back (hapticlab.session.nwb, ``hapticlab export``)."""

from __future__ import annotations

import json
import sys
from dataclasses import fields
from importlib.util import find_spec

import numpy as np
import pytest

from hapticlab.analysis.pipeline import AnalysisConfig, analyze_session
from hapticlab.cli import main
from hapticlab.session import Apparatus, Trial, read_session
from hapticlab.session.recorder import Channel
from hapticlab.session.recording import ParticipantInfo, SessionRecording
from hapticlab.sim.session import SimulationConfig, simulate_session

needs_nwb = pytest.mark.skipif(
    find_spec("pynwb") is None or find_spec("nwbinspector") is None,
    reason="pynwb and nwbinspector not installed (pip install 'hapticlab[nwb]')",
)


def assert_sessions_equal(a, b) -> None:
    """Every field of two sessions and of all their trials equal (arrays bit for bit)."""
    for f in fields(a):
        if f.name in ("static", "dynamic", "path", "apparatus", "arm"):
            continue
        np.testing.assert_array_equal(getattr(a, f.name), getattr(b, f.name), err_msg=f.name)
    for part in ("apparatus", "arm"):
        for f in fields(getattr(a, part)):
            x, y = getattr(getattr(a, part), f.name), getattr(getattr(b, part), f.name)
            np.testing.assert_array_equal(x, y, err_msg=f"{part}.{f.name}")
    for task in ("static", "dynamic"):
        ta, tb = getattr(a, task), getattr(b, task)
        assert len(ta) == len(tb)
        for x, y in zip(ta, tb, strict=True):
            for f in fields(Trial):
                va, vb = getattr(x, f.name), getattr(y, f.name)
                if isinstance(va, np.ndarray) or isinstance(vb, np.ndarray):
                    assert va is not None and vb is not None, f"{x.name}: {f.name}"
                    assert va.dtype == vb.dtype == np.float64, f"{x.name}: {f.name}"
                    np.testing.assert_array_equal(va, vb, err_msg=f"{x.name}: {f.name}")
                elif isinstance(va, float) and np.isnan(va):
                    assert np.isnan(vb), f"{x.name}: {f.name}"
                else:
                    assert va == vb, f"{x.name}: {f.name}: {va!r} != {vb!r}"


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    """A small simulated session (the experiment design, one repeat, 1 kHz) and its export."""
    from hapticlab.session.nwb import export_nwb

    folder = tmp_path_factory.mktemp("nwb")
    cfg = SimulationConfig(
        seed=0, design="experiment", dynamic_repeats=1, sample_rate_hz=1000.0, T_mov=1.0
    )
    h5 = simulate_session(folder / "sim.h5", cfg)
    nwb = export_nwb(h5, folder / "sim.nwb", age="P27Y", sex="U")
    return folder, str(h5), nwb


@needs_nwb
def test_read_back_gives_the_same_session(simulated):
    from hapticlab.session.nwb import read_nwb

    _, h5, nwb = simulated
    a, b = read_session(h5), read_nwb(nwb)
    assert b.path == nwb
    assert a.pi_truth is not None and a.dynamic[0].K_q_truth is not None
    assert_sessions_equal(a, b)
    assert_sessions_equal(read_session(h5, with_truth=False), read_nwb(nwb, with_truth=False))


@needs_nwb
def test_estimates_from_nwb_equal_those_from_hdf5_to_the_last_bit(simulated):
    from hapticlab.session.nwb import read_nwb

    _, h5, nwb = simulated
    config = AnalysisConfig(method="fji")
    ra = analyze_session(read_session(h5, with_truth=False), config)
    rb = analyze_session(read_nwb(nwb, with_truth=False), config)
    for key in ("pi", "D_q", "K_q", "cutoff_hz"):
        np.testing.assert_array_equal(getattr(ra, key), getattr(rb, key), err_msg=key)
    assert np.all(np.isfinite(ra.pi))


@needs_nwb
def test_the_export_passes_nwbinspector_without_critical_findings(simulated):
    from nwbinspector import Importance, inspect_nwbfile

    _, _, nwb = simulated
    messages = [m for m in inspect_nwbfile(nwbfile_path=nwb) if m is not None]
    bad = [m for m in messages if m.importance.value >= Importance.CRITICAL.value]
    assert not bad, [(m.check_function_name, m.message) for m in bad]


@needs_nwb
def test_trials_table_and_series_hold_every_trial_attribute(simulated):
    from pynwb import NWBHDF5IO

    _, h5, nwb = simulated
    session = read_session(h5, with_truth=False)
    with NWBHDF5IO(nwb, "r") as io:
        f = io.read()
        trials = f.trials
        for col in ("task", "block", "perturbed", "angle", "onset", "aborted", "design_index"):
            assert col in trials.colnames
        n = len(session.static) + len(session.dynamic)
        assert len(trials) == n
        start, stop = trials["start_time"].data[:], trials["stop_time"].data[:]
        assert np.all(np.diff(start) > 0) and np.all(start[1:] >= stop[:-1])
        position = f.acquisition["Position"]["handle_position"]
        stamps = position.timestamps[:]
        assert np.all(np.diff(stamps) > 0)
        total = sum(t.n_samples for t in session.static + session.dynamic)
        assert position.data.shape == (total, 2) and stamps.shape == (total,)
        assert f.acquisition["sensor_force"].unit == "N"
        # one timestamps dataset, linked by the other series (h5py compares object ids)
        assert f.stimulus["perturbation_force"].timestamps == position.timestamps
        assert f.acquisition["sensor_force"].timestamps == position.timestamps
        assert f.subject.subject_id == session.participant_id and f.subject.age == "P27Y"
        assert f.processing["hapticlab"]["session"]["timeline"].data[0] == "synthetic"
        # a perturbed trial's onset time is its start plus onset samples
        row = int(np.flatnonzero(trials["perturbed"].data[:])[0])
        onset = trials["onset"].data[row]
        assert trials["onset_time"].data[row] == pytest.approx(start[row] + onset / 1000.0)
        first = trials["record_start"].data[row]
        assert stamps[first] == start[row]


# --- a recorded session: clock times, events, rig and protocol ------------------------------

RATE = 1000.0
RIG = """rig: test
devices:
  stage_x1: {kind: stage, backend: simulated, options: {axis: 0}}
  force: {kind: force_sensor, backend: jr3_can, options: {rate_hz: 1000}}
"""
PROTOCOL = "name: tiny\n"


def _trial(task: str, index: int, design_index: int, x: np.ndarray, perturbed: bool) -> Trial:
    n = x.shape[0]
    return Trial(
        task=task,
        index=index,
        x=x.astype(np.float64),
        f_sensor=np.full((n, 2), 0.5 + index),
        u_pert=np.zeros((n, 2)),
        perturbed=perturbed,
        onset=5 if perturbed else -1,
        angle=0.25 if perturbed else float("nan"),
        mode="position" if task == "static" else "admittance",
        block=0,
        posture=np.array([0.0, 0.4]) if task == "static" else None,
        design_index=design_index,
        aborted=index == 0 and task == "dynamic",
        abort_reason="too slow" if index == 0 and task == "dynamic" else "",
    )


def _recording(path, info, app, table, protocol_file, rig_file, seed) -> SessionRecording:
    """A new recording of the test protocol and rig."""
    return SessionRecording.create(
        path,
        sample_rate_hz=RATE,
        participant=info,
        apparatus=app,
        protocol_text=PROTOCOL,
        protocol_file=protocol_file,
        rig_text=RIG,
        rig_file=rig_file,
        seed=seed,
        trial_list_table=table,
        software_version="test",
    )


def _record_segment(rec: SessionRecording, cycles: np.ndarray, t0: float) -> None:
    """Raw samples (t, x) of ``cycles`` cycles starting at clock time ``t0``."""
    raw = rec.raw_recorder("samples", [Channel("t", ()), Channel("x", (2,), np.float32)])
    for k, x in enumerate(cycles):
        raw.write((t0 + k / RATE, x))
    raw.close({})


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A two-segment recording: 1 static trial in segment 0, 2 dynamic ones after a resume."""
    path = tmp_path_factory.mktemp("rec") / "rec.h5"
    rng = np.random.default_rng(1)
    cycles0 = rng.uniform(-0.1, 0.1, (300, 2)).astype(np.float32)
    cycles0[:70] = cycles0[0]  # the handle held still: the trial's first samples recur
    cycles1 = rng.uniform(-0.1, 0.1, (400, 2)).astype(np.float32)
    table = {
        "design_index": np.arange(3),
        "task": np.array(["static", "dynamic", "dynamic"]),
        "perturbed": np.array([True, True, False]),
    }
    info = ParticipantInfo("R01", "left", 0.3, 0.33, np.array([0.0, -0.45]), 0.002, 0.003)
    app = Apparatus(np.diag([5.0, 5.0]), np.diag([20.0, 20.0]), np.diag([0.25, 0.25]), 2e-4)
    with _recording(path, info, app, table, "protocols/tiny.yaml", "devices/test.yaml", 5) as rec:
        _record_segment(rec, cycles0, 10.0)
        rec.log_event(10.05, "idle", "static_wait", "start")
        rec.add_trial(_trial("static", 0, 0, cycles0[50:150], True))
        rec.set_status("stopped by operator")
    with SessionRecording.resume(path) as rec:
        _record_segment(rec, cycles1, 0.0)  # the resumed run's clock starts anew
        rec.log_event(0.5, "idle", "dynamic_ready", "start")
        rec.add_trial(_trial("dynamic", 0, 1, cycles1[100:160], True))  # aborted, run again
        rec.add_trial(_trial("dynamic", 1, 1, cycles1[200:260], True))
        rec.add_trial(_trial("dynamic", 2, 2, cycles1[300:390], False))
        rec.set_status("completed")
    return path


@needs_nwb
def test_recorded_session_keeps_clock_times_events_rig_and_protocol(recorded, tmp_path):
    from pynwb import NWBHDF5IO

    from hapticlab.session.nwb import export_nwb, read_nwb

    out = export_nwb(recorded, tmp_path / "rec.nwb", age="P30Y/P40Y")
    assert_sessions_equal(read_session(recorded), read_nwb(out))
    with NWBHDF5IO(out, "r") as io:
        f = io.read()
        meta = f.processing["hapticlab"]
        assert meta["session"]["timeline"].data[0] == "recorded"
        offsets = meta["segments"]["offset_s"].data[:]
        start = f.trials["start_time"].data[:]
        task = list(f.trials["task"].data[:])
        assert task == ["static", "dynamic", "dynamic", "dynamic"]
        # the static trial starts at cycle 50 of segment 0 (clock 10 s)
        assert start[0] == pytest.approx(10.05)
        # segment 1 follows segment 0's end on the session clock
        assert offsets[0] == 0.0 and offsets[1] >= 10.0 + 300 / RATE
        np.testing.assert_allclose(start[1:], offsets[1] + np.array([0.1, 0.2, 0.3]))
        assert list(f.trials["aborted"].data[:]) == [False, True, False, False]
        assert f.trials["abort_reason"].data[1] == "too slow"
        events = meta["events"]
        np.testing.assert_allclose(events["t"].data[:], [10.05, 0.5 + offsets[1]])
        assert list(events["dest"].data[:]) == ["static_wait", "dynamic_ready"]
        assert set(f.devices) == {"stage_x1", "force"}
        assert "jr3_can" in f.devices["force"].description
        assert f.protocol == PROTOCOL
        assert f.data_collection == RIG
        names, files = meta["sources"]["source"].data[:], meta["sources"]["file"].data[:]
        sources = dict(zip(names, files, strict=True))
        assert sources == {"protocol": "protocols/tiny.yaml", "rig": "devices/test.yaml"}
        assert "left" in f.subject.description and "0.3300 m" in f.subject.description
        assert list(meta["trial_list"]["task"].data[:]) == ["static", "dynamic", "dynamic"]
        assert meta["apparatus"]["force_delay_s"].data[0] == 2e-4


@needs_nwb
def test_a_trial_missing_from_the_raw_stream_gives_a_synthetic_timeline(tmp_path):
    from pynwb import NWBHDF5IO

    from hapticlab.session.nwb import TRIAL_GAP_S, export_nwb

    path = tmp_path / "lost.h5"
    cycles = np.random.default_rng(2).uniform(-0.1, 0.1, (200, 2)).astype(np.float32)
    info = ParticipantInfo("R02", "right", 0.3, 0.33, np.array([0.0, -0.45]))
    app = Apparatus(np.eye(2) * 5.0, np.eye(2) * 20.0, np.eye(2) * 0.25)
    table = {"design_index": np.arange(2), "task": np.array(["dynamic", "dynamic"])}
    with _recording(path, info, app, table, "p.yaml", "r.yaml", 1) as rec:
        _record_segment(rec, cycles, 3.0)
        rec.add_trial(_trial("dynamic", 0, 0, cycles[10:60], False))
        rec.add_trial(_trial("dynamic", 1, 1, cycles[60:100] + 1.0, False))  # not in the stream
    out = export_nwb(path, tmp_path / "lost.nwb", age="P30Y")
    with NWBHDF5IO(out, "r") as io:
        f = io.read()
        assert f.processing["hapticlab"]["session"]["timeline"].data[0] == "synthetic"
        np.testing.assert_allclose(f.trials["start_time"].data[:], [0.0, 50 / RATE + TRIAL_GAP_S])


# --- the command line ----------------------------------------------------------------------


@needs_nwb
def test_cli_export_then_analyze_gives_the_hdf5_results(simulated, capsys):
    folder, h5, _ = simulated
    out = folder / "cli.nwb"
    assert main(["export", h5, "--nwb", str(out), "--age", "P27Y"]) == 0
    assert "NWB file written" in capsys.readouterr().out
    assert main(["export", h5, "--nwb", str(out)]) == 2
    assert "exists (use --overwrite)" in capsys.readouterr().err
    results = []
    for path in (h5, str(out)):
        js = folder / f"{len(results)}.json"
        assert main(["analyze", path, "--bootstrap", "5", "--json", str(js)]) == 0
        result = json.loads(js.read_text())
        result.pop("session")
        results.append(result)
    capsys.readouterr()
    assert results[0] == results[1]


@needs_nwb
def test_cli_bad_input_is_one_line(simulated, tmp_path, capsys):
    _, h5, _ = simulated
    assert main(["export", h5, "--nwb", str(tmp_path / "a.nwb"), "--age", "27 years"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "ISO 8601" in err and not (tmp_path / "a.nwb").exists()
    bogus = tmp_path / "bogus.nwb"
    bogus.write_text("not an NWB file\n")
    assert main(["analyze", str(bogus), "--bootstrap", "0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "bogus.nwb" in err and "not a readable NWB file" in err


@needs_nwb
def test_an_nwb_file_that_is_no_hapticlab_export_is_named(tmp_path, capsys):
    from datetime import datetime, timezone

    from pynwb import NWBHDF5IO, NWBFile

    path = tmp_path / "other.nwb"
    nwbfile = NWBFile("other", "id-1", datetime(2024, 5, 1, tzinfo=timezone.utc))
    with NWBHDF5IO(str(path), "w") as io:
        io.write(nwbfile)
    assert main(["analyze", str(path), "--bootstrap", "0"]) == 2
    err = capsys.readouterr().err
    assert "other.nwb" in err and "not a hapticlab export" in err and err.count("\n") == 1


def test_export_without_pynwb_says_how_to_install(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "pynwb", None)  # import pynwb now raises ImportError
    h5 = tmp_path / "any.h5"
    h5.write_bytes(b"")
    assert main(["export", str(h5), "--nwb", str(tmp_path / "out.nwb")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install 'hapticlab[nwb]'" in err
