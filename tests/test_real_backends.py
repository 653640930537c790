"""The real backends know no simulation: no branch on the clock's kind, no emulator.

The CiA 402, JR3, Net F/T and QTM backends (``hapticlab/devices/can``,
``hapticlab/devices/qtm``) talk to a python-can bus or a QTM host and nothing
else (issue 17, item 1; ``docs/emulators.md``, "Time"). What the emulated rig on a
simulated clock needs lives on the emulators' side
(``hapticlab/devices/emulators/virtual_bus.py``, the JR3 emulator's clock listener)
and in the rig (a device's ``emulator:``). The import-linter contract
``runtime-no-sim`` (``tests/test_layers.py``) keeps them from importing the
simulation; this file keeps them from asking about it: their code (docstrings and
comments aside) reads no ``simulated`` or ``kind`` of a clock, names no simulated,
emulated or real-time clock class and says no "emulator".
"""

from __future__ import annotations

import ast
import re
import textwrap
from pathlib import Path

import pytest

tomllib = pytest.importorskip("tomllib")  # Python 3.11+

ROOT = Path(__file__).resolve().parents[1]
REAL_BACKENDS = ("hapticlab/devices/can", "hapticlab/devices/qtm")
"""The packages of the real backends (and their codecs)."""

FORBIDDEN_WORDS = re.compile(r"simulat|emulat|realtimeclock|gridclock", re.IGNORECASE)
"""Words no identifier, attribute or string in their code contains."""

CLOCK_KIND_ATTRIBUTES = {"simulated", "kind"}
"""Attributes that tell a clock's kind."""

RUNTIME_PACKAGES = (
    "hapticlab.devices.can",
    "hapticlab.devices.qtm",
    "hapticlab.apparatus",
    "hapticlab.control",
    "hapticlab.protocols",
    "hapticlab.session",
)
"""The runtime packages issue 17 names: they never import the simulation or the emulators."""


def _docstrings(tree: ast.AST) -> set[int]:
    """ids of the docstring nodes (module, class, function, and attribute docstrings:
    a string expression statement)."""
    found = set()
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        for child in body if isinstance(body, list) else []:
            if (
                isinstance(child, ast.Expr)
                and isinstance(child.value, ast.Constant)
                and isinstance(child.value.value, str)
            ):
                found.add(id(child.value))
    return found


def clock_kind_findings(source: str, where: str = "<code>") -> list[str]:
    """Every place in ``source`` that asks about simulation: ``x.simulated``,
    ``clock.kind``, ``getattr(x, "simulated")``, and any identifier, attribute or
    string outside docstrings with a word of :data:`FORBIDDEN_WORDS`."""
    tree = ast.parse(source)
    docstrings = _docstrings(tree)
    found: list[str] = []

    def report(node: ast.AST, what: str) -> None:
        found.append(f"{where}:{getattr(node, 'lineno', '?')}: {what}")

    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute):
            if node.attr == "simulated" or (
                node.attr in CLOCK_KIND_ATTRIBUTES and "clock" in ast.unparse(node.value).lower()
            ):
                report(node, f"reads {ast.unparse(node)}")
            elif FORBIDDEN_WORDS.search(node.attr):
                report(node, f"attribute {node.attr!r}")
        elif isinstance(node, ast.Name) and FORBIDDEN_WORDS.search(node.id):
            report(node, f"name {node.id!r}")
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            if FORBIDDEN_WORDS.search(node.name):
                report(node, f"defines {node.name!r}")
        elif isinstance(node, ast.arg) and FORBIDDEN_WORDS.search(node.arg):
            report(node, f"argument {node.arg!r}")
        elif isinstance(node, ast.alias) and FORBIDDEN_WORDS.search(node.asname or node.name):
            report(node, f"imports {node.name!r}")
        elif isinstance(node, ast.ImportFrom) and FORBIDDEN_WORDS.search(node.module or ""):
            report(node, f"imports from {node.module!r}")
        elif (
            isinstance(node, ast.Constant)
            and isinstance(node.value, str)
            and id(node) not in docstrings
        ):
            if FORBIDDEN_WORDS.search(node.value):
                report(node, f"string {node.value[:40]!r}")
    return found


def _modules() -> list[Path]:
    files = sorted(p for d in REAL_BACKENDS for p in (ROOT / d).rglob("*.py"))
    assert len(files) >= 10, files  # the packages are where this test looks
    return files


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(ROOT)))
def test_a_real_backend_asks_nothing_about_simulation(path: Path):
    findings = clock_kind_findings(path.read_text(), str(path.relative_to(ROOT)))
    assert findings == []


@pytest.mark.parametrize(
    "code",
    [
        # the branches these backends had before issue 17
        'if getattr(self.clock, "simulated", False):\n    wait = 0.2',
        "simulated = bool(self.clock.simulated)",
        'if context.clock.kind == "realtime":\n    pass',
        "port = self.context.emulators[name].port",
        "from hapticlab.clock import SimulatedClock",
        "if isinstance(clock, RealTimeClock):\n    pass",
        "def _emulator_port(self):\n    return 0",
        'mode = "simulated"',
    ],
)
def test_the_check_finds_a_clock_kind_branch(code: str):
    assert clock_kind_findings(code), code


def test_docstrings_and_comments_may_name_the_emulators():
    code = textwrap.dedent(
        '''
        """The emulator of :mod:`hapticlab.devices.emulators.jr3` answers alike."""
        X = 1
        """On a simulated clock the emulated board streams on simulated time."""
        def read(self):
            """The newest pair (the emulator's, on the emulated rig)."""
            return self.bus  # the emulators' end is not ours
        '''
    )
    assert clock_kind_findings(code) == []


def test_the_runtime_contract_covers_the_runtime_packages():
    """``runtime-no-sim`` forbids the simulation and the emulators to every runtime
    package of issue 17 (``lint-imports`` itself runs in ``tests/test_layers.py``)."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    (contract,) = [c for c in config["contracts"] if c["id"] == "runtime-no-sim"]
    assert contract["type"] == "forbidden"
    sources = set(contract["source_modules"])
    for package in RUNTIME_PACKAGES:
        assert package in sources or any(package.startswith(f"{s}.") for s in sources), package
    assert {
        "hapticlab.sim",
        "hapticlab.devices.simulated",
        "hapticlab.devices.emulators",
    } <= set(contract["forbidden_modules"])
