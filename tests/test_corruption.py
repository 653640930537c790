"""A seeded subset of the corruption benchmark: no traceback, no silently changed result."""

from __future__ import annotations

import importlib.util
import sys
from collections import Counter
from pathlib import Path

BENCHMARK = Path(__file__).resolve().parents[1] / "benchmarks" / "corruption.py"


def _benchmark():
    spec = importlib.util.spec_from_file_location("corruption_benchmark", BENCHMARK)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def test_corrupted_sessions_give_clean_errors_or_unchanged_results():
    bench = _benchmark()
    outcomes = bench.run(n=140, seed=1, subset=40)
    counts = Counter(o.kind for o in outcomes)
    bad = [
        f"{o.kind}: {o.name}: {o.detail.strip()[-300:]}"
        for o in outcomes
        if o.kind in ("traceback", "changed")
    ]
    assert not bad, "\n".join(bad)
    assert len(outcomes) == 40 and counts["clean"] >= 20
    clean = [o.detail for o in outcomes if o.kind == "clean"]
    assert all("\n" not in d for d in clean)
