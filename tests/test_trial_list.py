"""The drawn trial list: the paper's design, reproducibility, the table round trip."""

from __future__ import annotations

import math
from collections import Counter
from pathlib import Path

import h5py
import numpy as np
import pytest

from hapticlab import design as paper
from hapticlab.protocols.design import (
    TABLE_COLUMNS,
    DesignEntry,
    draw_trial_list,
    resolve_seed,
    trial_list_from_table,
    trial_list_table,
)
from hapticlab.protocols.schema import load_protocol, parse_protocol

PROTOCOLS = Path(__file__).resolve().parents[1] / "protocols"


@pytest.fixture(scope="module")
def experiment():
    return load_protocol(PROTOCOLS / "experiment.yaml").spec


def _angle_counts(entries: list[DesignEntry]) -> Counter:
    return Counter(round(math.degrees(e.angle), 6) for e in entries if e.perturbed)


PAPER_DEG = [round(math.degrees(a), 6) for a in paper.perturbation_angles()]


def test_experiment_design(experiment):
    entries = draw_trial_list(experiment, 0)
    assert len(entries) == 280
    assert [e.design_index for e in entries] == list(range(280))
    static, dynamic = entries[:100], entries[100:]
    assert {e.task for e in static} == {"static"} and {e.task for e in dynamic} == {"dynamic"}

    # static: the postures in order, 20 each, each angle once per posture, all perturbed
    for k, posture in enumerate(paper.STATIC_POSTURES):
        group = static[20 * k : 20 * (k + 1)]
        assert all(e.posture == tuple(posture) for e in group)
        assert _angle_counts(group) == Counter(PAPER_DEG)
    assert all(e.perturbed and e.block == 0 for e in static)
    waits = np.array([e.wait for e in static])
    assert np.all((waits >= 1.0) & (waits <= 3.0)) and np.ptp(waits) > 1.0

    # dynamic: 3 blocks of 60, 20 perturbed each, every angle once per block, 3 times in all
    assert [e.block for e in dynamic] == [b for b in range(3) for _ in range(60)]
    assert all(e.posture is None for e in dynamic)
    assert sum(e.perturbed for e in dynamic) == 60
    for b in range(3):
        block = [e for e in dynamic if e.block == b]
        assert sum(e.perturbed for e in block) == 20
        assert _angle_counts(block) == Counter(PAPER_DEG)
    assert _angle_counts(dynamic) == Counter({a: 3 for a in PAPER_DEG})
    assert all(math.isnan(e.angle) for e in dynamic if not e.perturbed)
    waits = np.array([e.wait for e in dynamic])
    assert np.all((waits >= 0.5) & (waits <= 1.5))


def test_same_seed_same_list_other_seed_other_list(experiment):
    a, b, c = (draw_trial_list(experiment, s) for s in (7, 7, 8))
    assert a == b
    assert a != c
    assert [e.angle for e in a[:100]] != [e.angle for e in c[:100]]
    assert [e.perturbed for e in a[100:]] != [e.perturbed for e in c[100:]]


def test_seed_of_the_protocol_is_the_default():
    text = (PROTOCOLS / "dynamic.yaml").read_text().replace("seed: null", "seed: 11")
    spec = parse_protocol(text).spec
    assert spec.seed == 11
    assert draw_trial_list(spec) == draw_trial_list(spec, 11)
    assert resolve_seed(spec) == 11


def test_no_seed_anywhere_is_an_error(experiment):
    with pytest.raises(ValueError, match="seed"):
        draw_trial_list(experiment)
    seed = resolve_seed(experiment)
    assert 0 <= seed < 2**63
    assert draw_trial_list(experiment, seed) == draw_trial_list(experiment, seed)


def test_dynamic_only_matches_the_simulation_plan():
    from hapticlab.sim.session import SimulationConfig, _dynamic_plan

    spec = load_protocol(PROTOCOLS / "dynamic.yaml").spec
    entries = draw_trial_list(spec, 3)
    plan = _dynamic_plan(SimulationConfig(design="experiment"), np.random.default_rng(3))
    np.testing.assert_array_equal([e.angle for e in entries], [p[0] for p in plan])
    assert [e.block for e in entries] == [p[1] for p in plan]


def test_task_order_follows_tasks():
    text = (PROTOCOLS / "experiment.yaml").read_text()
    text = text.replace("tasks: [static, dynamic]", "tasks: [dynamic, static]")
    entries = draw_trial_list(parse_protocol(text).spec, 0)
    assert [e.task for e in entries] == ["dynamic"] * 180 + ["static"] * 100
    assert [e.design_index for e in entries] == list(range(280))


def _dynamic(**fields) -> str:
    body = "".join(f"  {k}: {v}\n" for k, v in fields.items())
    return "protocol: t\ntasks: [dynamic]\ndynamic:\n" + body


@pytest.mark.parametrize("blocks, per_block, times", [(2, 10, 1), (2, 30, 3), (4, 5, 1)])
def test_tiled_angles_are_split_into_the_blocks(blocks, per_block, times):
    spec = parse_protocol(
        _dynamic(blocks=blocks, trials_per_block=40, perturbed_per_block=per_block)
    ).spec
    entries = draw_trial_list(spec, 1)
    assert len(entries) == 40 * blocks
    for b in range(blocks):
        assert sum(e.perturbed for e in entries if e.block == b) == per_block
    assert _angle_counts(entries) == Counter({a: times for a in PAPER_DEG})


def test_no_perturbed_reaches():
    spec = parse_protocol(_dynamic(blocks=1, trials_per_block=5, perturbed_per_block=0)).spec
    entries = draw_trial_list(spec, 1)
    assert len(entries) == 5 and not any(e.perturbed for e in entries)


def test_static_repeats_are_permuted_together():
    spec = parse_protocol(
        "protocol: t\ntasks: [static]\nstatic:\n  repeats: 2\n  postures: [[0.0, 0.45]]\n"
    ).spec
    entries = draw_trial_list(spec, 2)
    assert len(entries) == 40
    assert _angle_counts(entries) == Counter({a: 2 for a in PAPER_DEG})
    first_half = {round(math.degrees(e.angle), 6) for e in entries[:20]}
    assert first_half != set(PAPER_DEG)  # not one permutation after the other (for this seed)


# ---------------------------------------------------------------------------- table
def test_table_columns_and_round_trip(experiment):
    entries = draw_trial_list(experiment, 0)
    table = trial_list_table(entries)
    assert tuple(table) == TABLE_COLUMNS
    assert table["design_index"].dtype == np.int64
    assert table["task"].dtype == np.dtype("S8")
    assert table["block"].dtype == np.int64
    assert table["posture"].dtype == np.float64 and table["posture"].shape == (280, 2)
    assert table["perturbed"].dtype == bool
    assert table["angle"].dtype == np.float64 and table["wait"].dtype == np.float64
    assert np.isnan(table["posture"][100:]).all() and not np.isnan(table["posture"][:100]).any()
    assert table["task"][0] == b"static" and table["task"][-1] == b"dynamic"
    assert trial_list_from_table(table) == entries


def test_table_round_trip_through_hdf5(experiment, tmp_path):
    entries = draw_trial_list(experiment, 4)
    with h5py.File(tmp_path / "design.h5", "w") as f:
        group = f.create_group("design")
        for name, column in trial_list_table(entries).items():
            group.create_dataset(name, data=column)
    with h5py.File(tmp_path / "design.h5", "r") as f:
        table = {name: f["design"][name][()] for name in f["design"]}
    assert trial_list_from_table(table) == entries


def test_empty_table_round_trip():
    table = trial_list_table([])
    assert table["posture"].shape == (0, 2)
    assert trial_list_from_table(table) == []


def test_table_errors():
    table = trial_list_table(
        [DesignEntry(0, "dynamic", 0, None, False, math.nan, 1.0)]  # one reach
    )
    del table["wait"]
    with pytest.raises(ValueError, match="wait"):
        trial_list_from_table(table)
    table = trial_list_table([DesignEntry(0, "dynamic", 0, None, False, math.nan, 1.0)])
    table["task"] = np.array([b"reach"], dtype="S8")
    with pytest.raises(ValueError, match="reach"):
        trial_list_from_table(table)


def test_entries_compare_nan_angles_equal():
    a = DesignEntry(0, "dynamic", 1, None, False, float("nan"), 0.7)
    b = DesignEntry(0, "dynamic", 1, None, False, float("nan"), 0.7)
    assert a == b and hash(a) == hash(b)
    assert a != DesignEntry(0, "dynamic", 1, None, True, 0.5, 0.7)
