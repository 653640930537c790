"""Compare two session files dataset by dataset: which are bit-identical, which differ.

Used to check that a change to the simulated rig leaves its data unchanged: record
the same protocol, rig and seed before and after, then compare, e.g.::

    hapticlab run protocols/small.yaml --rig devices/simulated.yaml --participant REF \\
        --file before.h5 --yes --seed 3 --plain
    (change the code, run again into after.h5)
    python benchmarks/compare_sessions.py before.h5 after.h5

Prints one line per dataset that differs (the largest absolute difference for
numbers of the same shape) and a count. ``loop_timing/*/compute`` (the wall-clock
compute time of each cycle) differs between any two runs.

``--steps``: where the second file's dataset has a ``quantisation_step`` attribute
(decision D65) and the first's has none, the first is rounded to that step before the
comparison: a file written before D65 against one written after, same run.
"""

from __future__ import annotations

import argparse
import sys

import h5py
import hdf5plugin  # noqa: F401 - the session files' compression filter
import numpy as np

from hapticlab.session.quantise import STEP_ATTR, quantise


def compare(a: h5py.File, b: h5py.File, steps: bool = False) -> tuple[int, list[str]]:
    """Number of datasets in ``a`` and a line per dataset that differs in ``b``."""
    lines: list[str] = []
    count = 0

    def visit(name: str, obj) -> None:
        nonlocal count
        if not isinstance(obj, h5py.Dataset):
            return
        count += 1
        if name not in b:
            lines.append(f"missing in the second file: {name}")
            return
        x, y = obj[()], b[name][()]
        if steps and STEP_ATTR in b[name].attrs and STEP_ATTR not in obj.attrs:
            x = quantise(x, tuple(np.atleast_1d(b[name].attrs[STEP_ATTR])))
        if x.shape != y.shape:
            lines.append(f"DIFF {name}: shape {x.shape} vs {y.shape}")
        elif x.dtype.names or x.dtype.kind in "OSU":
            if not np.array_equal(x, y):
                lines.append(f"DIFF {name}: {x.shape}")
        elif not np.array_equal(x, y, equal_nan=True):
            d = np.nanmax(np.abs(x.astype(float) - y.astype(float)))
            lines.append(f"DIFF {name}: {x.shape}, largest absolute difference {d:.3g}")

    a.visititems(visit)
    return count, lines


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("first")
    p.add_argument("second")
    p.add_argument("--steps", action="store_true", help="round the first to the second's steps")
    args = p.parse_args()
    with h5py.File(args.first, "r") as a, h5py.File(args.second, "r") as b:
        count, lines = compare(a, b, steps=args.steps)
    for line in lines:
        print(line)
    print(f"{count} datasets, {len(lines)} differ")
    return 0


if __name__ == "__main__":
    sys.exit(main())
