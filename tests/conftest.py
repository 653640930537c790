"""Shared fixtures: simulated sessions are made once per test run; a small protocol."""

import os

# Two pytest-xdist workers share two cores: BLAS threads on top of them only
# oversubscribe the machine and slow the end-to-end experiment that bounds the
# suite's wall time (set before numpy is imported; subprocesses inherit it).
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

from hapticlab.sim.session import SimulationConfig, simulate_session  # noqa: E402

LONGEST_FIRST = (
    "test_end_to_end.py",
    "test_emulated_rig.py",
    "test_cli.py",
    "test_validation.py",
    "test_protocol_run.py",
)
"""Test files that take minutes: collected first, so that with two pytest-xdist workers
(--dist loadfile) one of them does not end the run alone."""


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONGEST_FIRST)))


@pytest.fixture(scope="session")
def twin_session_path(tmp_path_factory):
    """A full simulation-design session of the linear arm (100 static, 60 perturbed reaches
    with twins), seed 0."""
    path = tmp_path_factory.mktemp("sessions") / "twins_seed0.h5"
    simulate_session(path, SimulationConfig(seed=0))
    return path


SMALL_PROTOCOL = (Path(__file__).resolve().parents[1] / "protocols" / "small.yaml").read_text()
"""A protocol of 8 trials (2 static, 2 blocks of 3 reaches, 2 of them perturbed)."""


@pytest.fixture
def small_protocol_text() -> str:
    return SMALL_PROTOCOL


@pytest.fixture
def small(tmp_path) -> Path:
    """The small protocol as a file."""
    path = tmp_path / "small.yaml"
    path.write_text(SMALL_PROTOCOL)
    return path


@pytest.fixture
def bus():
    """A scripted CAN bus (tests/scripted_bus.py), checked after the test for frames the
    script expected and the backend never sent."""
    from scripted_bus import ScriptedBus

    scripted = ScriptedBus()
    yield scripted
    scripted.shutdown()
    scripted.done()
