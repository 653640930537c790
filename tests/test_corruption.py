"""A seeded subset of the corruption benchmark: no traceback, no silently changed result.

Each case is also recovered (``recover_session``) and the new file read and analysed.
"""

from __future__ import annotations

import importlib.util
import sys
from collections import Counter
from pathlib import Path

import h5py
import numpy as np

from hapticlab.session.recover import recover_session

BENCHMARK = Path(__file__).resolve().parents[1] / "benchmarks" / "corruption.py"


def _benchmark():
    spec = importlib.util.spec_from_file_location("corruption_benchmark", BENCHMARK)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def test_corrupted_sessions_give_clean_errors_or_unchanged_results():
    bench = _benchmark()
    outcomes = bench.run(n=140, seed=1, subset=30)
    counts = Counter(o.kind for o in outcomes)
    bad = [
        f"{o.kind}: {o.name}: {o.detail.strip()[-300:]}"
        for o in outcomes
        if o.kind in ("traceback", "changed")
    ]
    assert not bad, "\n".join(bad)
    assert len(outcomes) == 30 and counts["clean"] >= 15
    clean = [o.detail for o in outcomes if o.kind == "clean"]
    assert all("\n" not in d for d in clean)


def test_recovered_file_of_a_damaged_session_analyses(tmp_path):
    bench = _benchmark()
    intact = bench.make_session(tmp_path)
    reference = bench.estimates(intact)
    damaged = tmp_path / "damaged.h5"
    damaged.write_bytes(Path(intact).read_bytes())
    with h5py.File(damaged, "r") as f:
        info = f["dynamic/trials/0004/x"].id.get_chunk_info(0)
    bench._flip(info.byte_offset + 100, 3)(str(damaged))
    report = recover_session(damaged, tmp_path / "recovered.h5")
    assert report.lost[0][0] == "/dynamic/trials/0004"
    assert len(report.kept) == 16 + 12 - 1
    values = bench.estimates(report.out)
    assert np.isfinite(values).all() and values.shape == reference.shape
    assert np.allclose(values[:3], reference[:3])  # the static task is whole: same pi
