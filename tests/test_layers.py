"""The layers of hapticlab hold: import-linter contracts and no hidden imports.

The contracts are in ``pyproject.toml`` (``[tool.importlinter]``) and described in
``docs/devices.md`` (Layers). An import of hapticlab inside a function hides an
edge from the contracts (and, when it dodges a cycle, the cycle itself), so it is
allowed only where listed below.
"""

from __future__ import annotations

import ast
import importlib
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

pytest.importorskip("importlinter")
tomllib = pytest.importorskip("tomllib")  # Python 3.11+

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "hapticlab"

CONTRACTS = {
    "layers",
    "model",
    "sim-no-analysis",
    "testbed-independent",
    "analysis-file-only",
    "session-no-control",
    "runtime-no-sim",
    "devices-below-protocols",
}
"""The contract ids the project promises (a contract removed from the file fails here)."""

FUNCTION_IMPORTS_ALLOWED: dict[str, str] = {
    # the CLI imports each command's code when the command runs, so `hapticlab --help`
    # and argument errors answer without loading numpy, scipy, h5py or numba
    "hapticlab/cli.py": "the CLI's lazy imports for a fast --help",
}
"""Files whose functions may import hapticlab, and why."""


PRIVATE_IMPORTS_ALLOWED: dict[str, str] = {}
"""Files that may still import a private name of another hapticlab module, and why."""


def _lint(config: Path) -> subprocess.CompletedProcess:
    """``lint-imports`` on ``config`` against this checkout's package, without a cache."""
    code = textwrap.dedent(
        f"""
        import sys
        from importlinter.cli import lint_imports
        sys.exit(lint_imports(config_filename={str(config)!r}, no_cache=True, no_logo=True))
        """
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-c", code],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_the_contracts_are_declared():
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    assert config["root_package"] == "hapticlab"
    assert {c["id"] for c in config["contracts"]} == CONTRACTS


def test_import_contracts_are_kept():
    run = _lint(ROOT / "pyproject.toml")
    assert run.returncode == 0, run.stdout + run.stderr
    assert f"Contracts: {len(CONTRACTS)} kept, 0 broken." in run.stdout


def test_a_broken_contract_fails(tmp_path):
    """The linter run above would see a violation: the rig does import the devices."""
    config = tmp_path / "broken.toml"
    config.write_text(
        textwrap.dedent(
            """
            [tool.importlinter]
            root_package = "hapticlab"

            [[tool.importlinter.contracts]]
            name = "rig without devices"
            type = "forbidden"
            source_modules = ["hapticlab.rig"]
            forbidden_modules = ["hapticlab.devices"]
            """
        )
    )
    run = _lint(config)
    assert run.returncode != 0
    assert "BROKEN" in run.stdout and "hapticlab.rig -> hapticlab.devices" in run.stdout


def _imports_hapticlab(node: ast.AST) -> str | None:
    if isinstance(node, ast.ImportFrom):
        module = node.module or ""
        if node.level or module == "hapticlab" or module.startswith("hapticlab."):
            return "." * node.level + module
    elif isinstance(node, ast.Import):
        for alias in node.names:
            if alias.name == "hapticlab" or alias.name.startswith("hapticlab."):
                return alias.name
    return None


def function_level_imports(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every hapticlab import inside a function of ``path``."""
    found: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
            for inner in ast.walk(node):
                module = _imports_hapticlab(inner)
                if module is not None:
                    found.append((inner.lineno, module))
    return sorted(set(found))


def test_function_level_imports_finds_them(tmp_path):
    source = tmp_path / "m.py"
    source.write_text(
        "import numpy\nfrom hapticlab import rig\n\n"
        "def f():\n    import numpy as np\n    from hapticlab.sim import arm\n"
        "    from . import x\n    return np\n"
    )
    assert function_level_imports(source) == [(6, "hapticlab.sim"), (7, ".")]


def test_no_hapticlab_import_inside_a_function():
    offending = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if rel in FUNCTION_IMPORTS_ALLOWED:
            continue
        offending += [f"{rel}:{line}: {module}" for line, module in function_level_imports(path)]
    assert not offending, "imports inside functions (break the cycle instead):\n" + "\n".join(
        offending
    )


def test_the_allowlist_is_still_needed():
    for rel in FUNCTION_IMPORTS_ALLOWED:
        assert function_level_imports(ROOT / rel), f"{rel} no longer needs its allowlist entry"


def private_imports(path: Path) -> list[tuple[int, str]]:
    """(line, name) of every ``_private`` name ``path`` imports from another hapticlab module."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom) and _imports_hapticlab(node) is not None:
            found += [
                (node.lineno, alias.name)
                for alias in node.names
                if alias.name.startswith("_") and not alias.name.startswith("__")
            ]
    return found


def test_no_private_name_is_imported_across_modules():
    offending = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if rel not in PRIVATE_IMPORTS_ALLOWED:
            offending += [f"{rel}:{line}: {name}" for line, name in private_imports(path)]
    assert not offending, "private names imported from other modules:\n" + "\n".join(offending)
    for rel in PRIVATE_IMPORTS_ALLOWED:
        assert private_imports(ROOT / rel), f"{rel} no longer needs its allowlist entry"


@pytest.mark.parametrize(
    "package",
    [
        "hapticlab.analysis",
        "hapticlab.apparatus",
        "hapticlab.config",
        "hapticlab.control",
        "hapticlab.devices",
        "hapticlab.model",
        "hapticlab.protocols",
        "hapticlab.session",
        "hapticlab.sim",
        "hapticlab.validation",
    ],
)
def test_every_subpackage_exports_its_public_names(package):
    """Each subpackage lists its public names in ``__all__`` and every one resolves."""
    module = importlib.import_module(package)
    names = getattr(module, "__all__", None)
    assert names, f"{package} has no __all__"
    missing = [n for n in names if getattr(module, n, None) is None]
    assert not missing, f"{package}.__all__ names what it does not have: {missing}"
