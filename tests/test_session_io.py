"""Round trip and validation tests of the session file format (docs/data-format.md)."""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from hapticlab.session import (
    FORMAT_NAME,
    FORMAT_VERSION,
    Apparatus,
    ArmGeometry,
    Session,
    SessionFormatError,
    SessionWriter,
    Trial,
    read_session,
    write_session,
)
from hapticlab.session.model import BLOSC_FILTER_ID
from hapticlab.session.quantise import TRIAL_STEPS, quantise

N = 50
RATE = 1000.0


def make_trial(task: str, index: int, rng: np.random.Generator, **overrides) -> Trial:
    """A trial of N samples with random data; ``overrides`` replace Trial fields."""
    fields = dict(
        task=task,
        index=index,
        x=rng.normal(scale=0.1, size=(N, 2)),
        f_sensor=rng.normal(size=(N, 2)),
        u_pert=np.zeros((N, 2)),
        perturbed=False,
        onset=-1,
        angle=float("nan"),
        mode="admittance",
        block=index // 2,
        posture=np.array([0.05 * index, 0.4]) if task == "static" else None,
    )
    fields.update(overrides)
    return Trial(**fields)


def make_session() -> Session:
    """2 static and 3 dynamic trials; dynamic 0001 is perturbed, twin of 0000, with truth."""
    rng = np.random.default_rng(0)
    u_pert = np.zeros((N, 2))
    u_pert[20:30] = [3.0, -1.5]
    static = [
        make_trial("static", 0, rng),
        make_trial("static", 1, rng, mode="position", design_index=4),
    ]
    dynamic = [
        make_trial("dynamic", 0, rng),
        make_trial(
            "dynamic",
            1,
            rng,
            u_pert=u_pert,
            perturbed=True,
            onset=20,
            angle=0.75,
            twin=0,
            K_q_truth=np.tile([[10.0, 2.0], [2.0, 8.0]], (N, 1, 1)),
            D_q_truth=rng.normal(size=(N, 2, 2)),
        ),
        make_trial("dynamic", 2, rng, aborted=True, abort_reason="left the start area"),
    ]
    return Session(
        sample_rate_hz=RATE,
        participant_id="P07",
        created="2024-05-01T10:00:00+00:00",
        apparatus=Apparatus(
            M_adm=np.diag([5.0, 5.0]),
            D_adm=np.diag([2.0, 3.0]),
            M_handle=np.diag([0.4, 0.4]),
            force_delay_s=0.000375,
        ),
        arm=ArmGeometry(l1=0.3, l2=0.35, shoulder=np.array([0.0, -0.45])),
        static=static,
        dynamic=dynamic,
        pi_truth=np.array([0.1, 0.05, 0.03]),
    )


def assert_same(a: object, b: object, skip: tuple[str, ...] = ()) -> None:
    """Field-by-field equality of two dataclasses (NaN equals NaN); ``skip`` names fields."""
    for field in dataclasses.fields(a):
        if field.name in skip:
            continue
        va, vb = getattr(a, field.name), getattr(b, field.name)
        if dataclasses.is_dataclass(va):
            assert_same(va, vb)
        elif isinstance(va, list):
            assert len(va) == len(vb), field.name
            for ia, ib in zip(va, vb, strict=True):
                assert_same(ia, ib)
        elif field.name in ("K_q_truth", "D_q_truth") and va is not None:
            # truth is stored as float32 (docs/data-format.md)
            np.testing.assert_allclose(vb, va, rtol=1e-6, atol=1e-6, err_msg=field.name)
        elif field.name in TRIAL_STEPS:
            # stored as the nearest multiple of its step (docs/data-format.md, D65)
            np.testing.assert_equal(vb, quantise(np.asarray(va), TRIAL_STEPS[field.name]))
            assert np.max(np.abs(vb - va)) <= TRIAL_STEPS[field.name] / 2, field.name
        else:
            np.testing.assert_equal(vb, va, err_msg=field.name)


@pytest.fixture
def session_file(tmp_path: Path) -> Path:
    path = tmp_path / "session.h5"
    write_session(path, make_session())
    return path


# --- round trip --------------------------------------------------------------------------


def test_round_trip_keeps_every_field(session_file: Path) -> None:
    session = make_session()
    back = read_session(session_file)
    assert back.path == str(session_file)
    assert_same(session, back, skip=("path",))


def test_read_values_are_python_types(session_file: Path) -> None:
    back = read_session(session_file)
    trial = back.trial("dynamic", 1)
    assert type(trial.perturbed) is bool
    assert type(trial.onset) is int and type(trial.block) is int and type(trial.twin) is int
    assert type(trial.angle) is float and type(trial.mode) is str
    assert type(back.trial("dynamic", 2).aborted) is bool
    assert type(back.sample_rate_hz) is float and type(back.participant_id) is str
    assert trial.x.dtype == np.float64


def test_file_layout(session_file: Path) -> None:
    with h5py.File(session_file, "r") as f:
        assert f.attrs["format"] == FORMAT_NAME
        assert f.attrs["format_version"] == FORMAT_VERSION
        assert sorted(f["dynamic/trials"]) == ["0000", "0001", "0002"]
        group = f["dynamic/trials/0001"]
        assert group["x"].dtype == np.float64
        assert "aborted" not in group.attrs  # optional attributes only when set
        assert f["dynamic/trials/0002"].attrs["abort_reason"] == "left the start area"
        for key in ("K_q", "D_q"):
            ds = group["truth"][key]
            assert ds.dtype == np.float32 and ds.compression is None


def test_samples_are_compressed_then_checksummed(session_file: Path) -> None:
    with h5py.File(session_file, "r") as f:
        for key in ("x", "f_sensor", "u_pert"):
            ds = f["dynamic/trials/0001"][key]
            filters = ds.id.get_create_plist()
            ids = [filters.get_filter(i)[0] for i in range(filters.get_nfilters())]
            # Blosc, then the checksum: it covers the bytes on disk
            assert ids == [BLOSC_FILTER_ID, h5py.h5z.FILTER_FLETCHER32]


def test_uncompressed_file_of_the_same_version_reads(
    session_file: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import hapticlab.session.writer as writer

    monkeypatch.setattr(writer, "COMPRESSION", {})
    old = tmp_path / "uncompressed.h5"
    write_session(old, make_session())
    with h5py.File(old, "r") as f:
        assert f["dynamic/trials/0001/x"].compression is None
    assert_same(read_session(old), read_session(session_file), skip=("path",))


def test_without_truth_arrays(session_file: Path) -> None:
    back = read_session(session_file, with_truth=False)
    trial = back.trial("dynamic", 1)
    assert trial.K_q_truth is None and trial.D_q_truth is None
    np.testing.assert_array_equal(back.pi_truth, [0.1, 0.05, 0.03])
    assert_same(make_session(), back, skip=("path", "dynamic"))


def test_single_task_session(tmp_path: Path) -> None:
    session = make_session()
    session.static = []
    session.pi_truth = None
    path = tmp_path / "dynamic_only.h5"
    write_session(path, session)
    with h5py.File(path, "r") as f:
        assert "static" not in f and "truth" not in f
    back = read_session(path)
    assert back.static == [] and back.pi_truth is None
    assert len(back.dynamic) == 3


def test_trials_sorted_by_index(tmp_path: Path) -> None:
    session = make_session()
    path = tmp_path / "unordered.h5"
    with SessionWriter(
        path,
        sample_rate_hz=RATE,
        participant_id="P07",
        apparatus=session.apparatus,
        arm=session.arm,
    ) as writer:
        for trial in reversed(session.dynamic):
            writer.add_trial(trial)
    back = read_session(path)
    assert [t.index for t in back.dynamic] == [0, 1, 2]
    assert back.created.endswith("+00:00")  # default creation time is UTC


def test_extra_attributes_and_datasets_are_ignored(session_file: Path) -> None:
    with h5py.File(session_file, "r+") as f:
        f.attrs["lab"] = "ITR"
        f.create_group("calibration").create_dataset("offsets", data=np.ones(6))
        f["apparatus"].attrs["serial"] = 1234
        group = f["dynamic/trials/0001"]
        group.attrs["operator"] = "ab"
        group.create_dataset("emg", data=np.ones((N, 8)))
        group["truth"].create_dataset("K_x", data=np.ones((N, 2, 2)))
        f["static"].attrs["note"] = "fine"
    assert_same(make_session(), read_session(session_file), skip=("path",))


def test_string_attributes_as_bytes_and_foreign_scalars(session_file: Path) -> None:
    with h5py.File(session_file, "r+") as f:
        f.attrs["format"] = np.bytes_(FORMAT_NAME)  # fixed-length ASCII, read back as bytes
        f.attrs["format_version"] = np.array([1.0])  # e.g. a (1,) double from MATLAB
        group = f["dynamic/trials/0001"]
        group.attrs["mode"] = np.bytes_("admittance")
        group.attrs["perturbed"] = np.uint8(1)
    back = read_session(session_file)
    trial = back.trial("dynamic", 1)
    assert trial.mode == "admittance" and trial.perturbed is True


def test_hand_written_minimal_file(tmp_path: Path) -> None:
    """The h5py example of docs/data-format.md: a file written without hapticlab."""
    path = tmp_path / "minimal.h5"
    n = 500
    x = np.zeros((n, 2))
    with h5py.File(path, "w") as f:
        f.attrs["format"] = "hapticlab.session"
        f.attrs["format_version"] = 1
        f.attrs["sample_rate_hz"] = 1000.0
        f.attrs["participant"] = "P01"
        f.attrs["created"] = "2024-05-01T10:00:00+00:00"
        app = f.create_group("apparatus")
        app.attrs["M_adm"] = np.diag([5.0, 5.0])
        app.attrs["D_adm"] = np.diag([2.0, 2.0])
        app.attrs["M_handle"] = np.diag([0.4, 0.4])
        arm = f.create_group("participant")
        arm.attrs["l1"] = 0.30
        arm.attrs["l2"] = 0.35
        arm.attrs["shoulder"] = [0.0, -0.45]
        trial = f.create_group("dynamic/trials/0000")
        trial["x"] = x
        trial["f_sensor"] = np.zeros((n, 2))
        trial["u_pert"] = np.zeros((n, 2))
        trial.attrs["perturbed"] = False
        trial.attrs["onset"] = -1
        trial.attrs["angle"] = np.nan
        trial.attrs["mode"] = "admittance"
        trial.attrs["block"] = 0
    session = read_session(path)
    assert session.static == [] and len(session.dynamic) == 1
    assert session.dynamic[0].n_samples == n and session.dynamic[0].design_index is None
    assert session.apparatus.force_delay_s == 0.0  # optional: a sensor without a known delay


# --- writer ------------------------------------------------------------------------------


def test_writer_refuses_existing_file_unless_overwrite(session_file: Path) -> None:
    with pytest.raises(FileExistsError, match="overwrite"):
        write_session(session_file, make_session())
    session = make_session()
    session.participant_id = "P08"
    write_session(session_file, session, overwrite=True)
    assert read_session(session_file).participant_id == "P08"


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"x": np.zeros((N, 3))}, "x must have shape"),
        ({"u_pert": np.zeros((N - 1, 2))}, "u_pert has 49 samples"),
        ({"f_sensor": np.full((N, 2), np.nan)}, "non-finite value at sample 0"),
        ({"mode": "impedance"}, "mode must be one of"),
        ({"task": "reaching"}, "task must be one of"),
        ({"perturbed": True, "onset": -1}, "onset"),
        ({"onset": 3}, "onset -1"),
        ({"K_q_truth": np.zeros((N, 2))}, "K_q_truth must have shape"),
        ({"posture": None}, "needs a posture"),
    ],
)
def test_writer_rejects_bad_trial(tmp_path: Path, overrides: dict, match: str) -> None:
    session = make_session()
    trial = dataclasses.replace(session.static[0], **overrides)
    with SessionWriter(
        tmp_path / "s.h5",
        sample_rate_hz=RATE,
        participant_id="P07",
        apparatus=session.apparatus,
        arm=session.arm,
    ) as writer:
        with pytest.raises(ValueError, match=match):
            writer.add_trial(trial)


def test_writer_rejects_duplicate_trial_and_dangling_twin(tmp_path: Path) -> None:
    session = make_session()
    with SessionWriter(
        tmp_path / "dup.h5",
        sample_rate_hz=RATE,
        participant_id="P07",
        apparatus=session.apparatus,
        arm=session.arm,
    ) as writer:
        assert writer.add_trial(session.dynamic[0]) == "/dynamic/trials/0000"
        with pytest.raises(ValueError, match="already written"):
            writer.add_trial(session.dynamic[0])
    session.dynamic[1].twin = 9
    path = tmp_path / "twin.h5"
    with pytest.raises(ValueError, match="twin 9"):
        write_session(path, session)
    assert not path.exists()


def test_writer_flushes_after_each_trial(tmp_path: Path) -> None:
    """A second process sees the trial while the writer still holds the file open.

    HDF5 refuses to open a file twice in one process with different locking
    flags, so the check runs ``read_session`` in a subprocess with locking off.
    """
    session = make_session()
    path = tmp_path / "live.h5"
    code = (
        "import sys; from hapticlab.session import read_session; "
        "s = read_session(sys.argv[1]); print(len(s.static), len(s.dynamic))"
    )
    env = dict(os.environ, HDF5_USE_FILE_LOCKING="FALSE")
    env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).parents[1]), env.get("PYTHONPATH", "")])
    with SessionWriter(
        path,
        sample_rate_hz=RATE,
        participant_id="P07",
        apparatus=session.apparatus,
        arm=session.arm,
    ) as writer:
        writer.add_trial(session.dynamic[0])
        writer.add_trial(session.dynamic[1])
        run = subprocess.run(
            [sys.executable, "-c", code, str(path)], env=env, capture_output=True, text=True
        )
        assert run.returncode == 0, run.stderr
        assert run.stdout.split() == ["0", "2"]


# --- bad files ---------------------------------------------------------------------------

T1 = "/dynamic/trials/0001"  # the perturbed dynamic trial
T0 = "/dynamic/trials/0000"  # an unperturbed dynamic trial
S0 = "/static/trials/0000"


def _replace(f: h5py.File, name: str, data: np.ndarray) -> None:
    del f[name]
    f[name] = data


def _nan_sample(f: h5py.File) -> None:
    data = f[f"{T1}/f_sensor"][()]
    data[17, 1] = np.nan
    _replace(f, f"{T1}/f_sensor", data)


BAD_FILES = {
    "missing dataset": (lambda f: f[T1].__delitem__("f_sensor"), [T1, "f_sensor", "missing"]),
    "wrong shape": (lambda f: _replace(f, f"{T1}/x", np.zeros((N, 3))), [T1, "'x'", "(N, 2)"]),
    "length mismatch": (
        lambda f: _replace(f, f"{T0}/u_pert", np.zeros((N - 1, 2))),
        [T0, "u_pert", "49 samples"],
    ),
    "nan sample": (_nan_sample, [T1, "f_sensor", "sample 17"]),
    "onset out of range": (lambda f: f[T1].attrs.__setitem__("onset", N), [T1, "onset", "50"]),
    "onset -1 perturbed": (lambda f: f[T1].attrs.__setitem__("onset", -1), [T1, "onset"]),
    "onset unperturbed": (lambda f: f[T0].attrs.__setitem__("onset", 5), [T0, "onset", "-1"]),
    "missing trial attribute": (lambda f: f[T0].attrs.__delitem__("block"), [T0, "block"]),
    "bad mode": (lambda f: f[T0].attrs.__setitem__("mode", "impedance"), [T0, "mode"]),
    "bad group name": (
        lambda f: f.move(T0, "/dynamic/trials/7"),
        ["/dynamic/trials/7", "4 digits"],
    ),
    "twin pointing nowhere": (lambda f: f[T1].attrs.__setitem__("twin", 9), [T1, "twin", "9"]),
    "static without posture": (lambda f: f[S0].attrs.__delitem__("posture"), [S0, "posture"]),
    "posture wrong shape": (
        lambda f: f[S0].attrs.__setitem__("posture", [1.0, 2.0, 3.0]),
        [S0, "posture", "(2,)"],
    ),
    "truth wrong shape": (
        lambda f: _replace(f, f"{T1}/truth/K_q", np.zeros((N, 2))),
        [T1, "truth/K_q", "(N, 2, 2)"],
    ),
    "bad format name": (lambda f: f.attrs.__setitem__("format", "other.format"), ["format"]),
    "missing format": (lambda f: f.attrs.__delitem__("format"), ["format"]),
    "format_version 2": (
        lambda f: f.attrs.__setitem__("format_version", 2),
        ["format_version", "2", "supported versions: 1"],
    ),
    "missing participant attribute": (
        lambda f: f.attrs.__delitem__("participant"),
        ["participant"],
    ),
    "missing arm length": (lambda f: f["participant"].attrs.__delitem__("l2"), ["l2"]),
    "apparatus wrong shape": (
        lambda f: f["apparatus"].attrs.__setitem__("D_adm", np.ones(2)),
        ["D_adm", "(2, 2)"],
    ),
    "negative force delay": (
        lambda f: f["apparatus"].attrs.__setitem__("force_delay_s", -0.001),
        ["force_delay_s", "/apparatus", "-0.001"],
    ),
    "force delay of a second": (
        lambda f: f["apparatus"].attrs.__setitem__("force_delay_s", 1.0),
        ["force_delay_s", "[0, 0.1] s"],
    ),
    "pi wrong shape": (lambda f: f["truth"].attrs.__setitem__("pi", np.ones(2)), ["pi", "(3,)"]),
}


@pytest.mark.parametrize("kind", list(BAD_FILES))
def test_bad_file_is_rejected(session_file: Path, kind: str) -> None:
    corrupt, expected = BAD_FILES[kind]
    with h5py.File(session_file, "r+") as f:
        corrupt(f)
    with pytest.raises(SessionFormatError) as info:
        read_session(session_file)
    message = str(info.value)
    assert str(session_file) in message
    for text in expected:
        assert text in message, f"{text!r} not in {message!r}"


def test_bad_truth_is_rejected_even_without_reading_it(session_file: Path) -> None:
    with h5py.File(session_file, "r+") as f:
        _replace(f, f"{T1}/truth/D_q", np.zeros((N + 1, 2, 2)))
    with pytest.raises(SessionFormatError, match="truth/D_q"):
        read_session(session_file, with_truth=False)


def test_error_names_trial_and_dataset_fields(session_file: Path) -> None:
    with h5py.File(session_file, "r+") as f:
        del f[f"{T1}/x"]
    with pytest.raises(SessionFormatError) as info:
        read_session(session_file)
    assert info.value.trial == T1 and info.value.dataset == "x"
    assert info.value.path == str(session_file)


def test_not_an_hdf5_file(tmp_path: Path) -> None:
    path = tmp_path / "session.h5"
    path.write_text("time,x,y\n0,0,0\n")
    with pytest.raises(SessionFormatError, match="not an HDF5 file"):
        read_session(path)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(SessionFormatError, match="file not found"):
        read_session(tmp_path / "nothing.h5")


def test_read_truth_windows_reads_slices(tmp_path):
    """Truth can be read over sample ranges without loading whole records."""
    from hapticlab.session import read_truth_windows

    path = tmp_path / "truth.h5"
    session = make_session()
    write_session(path, session)
    with_truth = [t for t in session.dynamic if t.K_q_truth is not None]
    t = with_truth[0]
    parts = read_truth_windows(
        path, "dynamic", [(t.index, 5, 15), (session.dynamic[0].index, 0, 3)]
    )
    np.testing.assert_allclose(parts[0][0], t.K_q_truth[5:15], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(parts[0][1], t.D_q_truth[5:15], rtol=1e-6, atol=1e-6)
    if session.dynamic[0].K_q_truth is None:
        assert parts[1] is None
