"""Many sessions at once: one executor helper for validate and analyze; study folders."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from hapticlab.cli import main
from hapticlab.parallel import map_unordered

FAST = ["--method", "gom", "--bootstrap", "0"]


def _square(x: int) -> int:
    if x == 3:
        raise ValueError("three")
    return x * x


@pytest.mark.parametrize("workers", [1, 2])
def test_map_unordered_yields_every_result_and_every_failure(workers):
    got = dict(map_unordered(_square, [(i,) for i in range(6)], workers=workers))
    assert sorted(got) == list(range(6))
    assert isinstance(got[3], ValueError) and str(got[3]) == "three"
    assert {i: v for i, v in got.items() if i != 3} == {i: i * i for i in (0, 1, 2, 4, 5)}


@pytest.fixture
def three_sessions(twin_session_path, tmp_path) -> list[str]:
    paths = [twin_session_path]
    for name in ("b.h5", "c.h5"):
        paths.append(tmp_path / name)
        shutil.copy(twin_session_path, paths[-1])
    return [str(p) for p in paths]


def _analyze(paths, tmp_path, name, *extra) -> dict:
    out = tmp_path / f"{name}.json"
    assert main(["analyze", *map(str, paths), *FAST, "--json", str(out), *extra]) == 0
    return json.loads(out.read_text())


def test_workers_give_the_results_of_one_worker(three_sessions, tmp_path):
    one = _analyze(three_sessions, tmp_path, "one")
    two = _analyze(three_sessions, tmp_path, "two", "--workers", "2")
    assert one == two  # every estimate, in the order of the command line
    assert [p["session"] for p in two["participants"]] == [
        p["session"] for p in one["participants"]
    ]
    assert len({p["session"] for p in two["participants"]}) == 3


def test_a_failing_file_among_several_is_one_line(three_sessions, tmp_path, capsys):
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"not hdf5")
    assert main(["analyze", three_sessions[0], str(bad), *FAST, "--workers", "2"]) == 2
    err = capsys.readouterr().err
    assert "bad.h5" in err and "Traceback" not in err


def _study(tmp_path, session, subs, listed) -> Path:
    root = tmp_path / "study"
    for sub in subs:
        folder = root / sub / "ses-01"
        folder.mkdir(parents=True)
        shutil.copy(session, folder / f"{sub}_ses-01_experiment.h5")
    rows = ["participant_id\tage\tsex"] + [f"{p}\t27\tF" for p in listed]
    (root / "participants.tsv").write_text("\n".join(rows) + "\n")
    return root


def test_a_study_folder_gives_table_3_in_participant_order(twin_session_path, tmp_path, capsys):
    root = _study(tmp_path, twin_session_path, ["sub-01", "sub-02"], ["sub-02", "sub-01"])
    data = _analyze([root], tmp_path, "study")
    assert [p["participant"] for p in data["participants"]] == ["sub-02", "sub-01"]
    assert data["participants"][0]["participant_in_file"] == "SIM01"
    text = capsys.readouterr().out
    assert text.index("sub-02") < text.index("sub-01") < text.index("Mean")


def test_a_study_folder_with_an_unlisted_participant_exits_2(twin_session_path, tmp_path, capsys):
    root = _study(tmp_path, twin_session_path, ["sub-01", "sub-02"], ["sub-01"])
    assert main(["analyze", str(root), *FAST]) == 2
    assert "does not list sub-02" in capsys.readouterr().err


def test_a_local_dask_cluster_gives_the_results_of_one_worker(three_sessions, tmp_path):
    distributed = pytest.importorskip("dask.distributed")
    one = _analyze(three_sessions[:2], tmp_path, "one")
    with distributed.LocalCluster(n_workers=2, processes=False, dashboard_address=None) as cluster:
        dask = _analyze(
            three_sessions[:2], tmp_path, "dask", "--scheduler", cluster.scheduler_address
        )
    assert dask == one


def test_an_unreachable_scheduler_is_one_line(twin_session_path, capsys):
    pytest.importorskip("dask.distributed")
    code = main(["analyze", str(twin_session_path), *FAST, "--scheduler", "tcp://127.0.0.1:1"])
    assert code == 2
    assert "no Dask scheduler at tcp://127.0.0.1:1" in capsys.readouterr().err
