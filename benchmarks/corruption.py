"""Benchmark: damaged session files give one clean error, never a traceback or a wrong result.

A small simulated session (1 kHz, 16 static and 12 dynamic trials, about
2 MB) is corrupted in many ways: bit flips in sample data, in metadata (object
headers, B-trees, heaps) and anywhere; truncation at many offsets; zeroed
ranges; deleted and renamed datasets, attributes and trials; dangling soft and
external links; absurd attribute values. Each corrupted copy is read with
``read_session`` and analysed with ``analyze_session`` in-process, and
``recover_session`` copies what reads into a new file, which is read and
analysed too.

Prints the counts of
- clean errors (``SessionFormatError`` or ``ValueError``, one line each),
- unchanged results (the damage did not reach anything the analysis uses),
- tracebacks (any other exception, of reading, analysing or recovering; must be 0),
- silently changed results (estimates differ from the intact file's; must be 0).

Usage:  PYTHONPATH=. python benchmarks/corruption.py [--n 160] [--seed 0] [--verbose]
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
import traceback
import warnings
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from hapticlab.analysis.pipeline import AnalysisConfig, analyze_session
from hapticlab.session import SessionFormatError, read_session, write_session
from hapticlab.session.errors import SessionWriteError
from hapticlab.session.recover import recover_session
from hapticlab.sim.session import SimulationConfig, simulate_session

CONFIG = AnalysisConfig(keep_s=0.4)
Corruption = Callable[[str], None]


def make_session(folder: str | os.PathLike) -> str:
    """A small session file in ``folder`` (simulated, then cut down); its path."""
    folder = Path(folder)
    full = folder / "full.h5"
    simulate_session(
        full, SimulationConfig(seed=0, dynamic_repeats=1, T_mov=1.0, sample_rate_hz=1000.0)
    )
    session = read_session(full)
    full.unlink()

    def subset(trials: list, n: int) -> list:
        keep = trials[:n]
        indices = {t.index for t in keep}
        return [t for t in keep if t.twin is None or t.twin in indices]

    session.static, session.dynamic = subset(session.static, 16), subset(session.dynamic, 12)
    for trial in session.static + session.dynamic:
        trial.K_q_truth = trial.D_q_truth = None
    path = folder / "small.h5"
    write_session(path, session)
    return str(path)


def estimates(path: str) -> np.ndarray:
    """pi, D and K of the session at ``path``, flattened."""
    result = analyze_session(read_session(path, with_truth=False), CONFIG)
    dy = result.dynamic_estimate
    return np.concatenate([result.pi.ravel(), dy.D.ravel(), dy.K.ravel()])


# --- where things are in the file ---------------------------------------------------------


def _chunk_ranges(path: str) -> list[tuple[str, int, int]]:
    """``(dataset, start, stop)`` byte ranges of every stored chunk of every dataset."""
    out: list[tuple[str, int, int]] = []

    def visit(name: str, obj: object) -> None:
        if isinstance(obj, h5py.Dataset) and obj.size:
            if obj.chunks is None:
                offset = obj.id.get_offset()
                if offset is not None:
                    out.append((name, offset, offset + obj.id.get_storage_size()))
                return
            for i in range(obj.id.get_num_chunks()):
                info = obj.id.get_chunk_info(i)
                out.append((name, info.byte_offset, info.byte_offset + info.size))

    with h5py.File(path, "r") as f:
        f.visititems(visit)
    return out


def _flip(offset: int, bit: int) -> Corruption:
    def apply(path: str) -> None:
        with open(path, "r+b") as fh:
            fh.seek(offset)
            byte = fh.read(1)[0]
            fh.seek(offset)
            fh.write(bytes([byte ^ (1 << bit)]))

    return apply


def _truncate(size: int) -> Corruption:
    def apply(path: str) -> None:
        os.truncate(path, size)

    return apply


def _zero(start: int, stop: int) -> Corruption:
    def apply(path: str) -> None:
        with open(path, "r+b") as fh:
            fh.seek(start)
            fh.write(bytes(stop - start))

    return apply


def _edit(action: Callable[[h5py.File], None]) -> Corruption:
    def apply(path: str) -> None:
        with h5py.File(path, "a") as f:
            action(f)

    return apply


def _set_attr(obj: str, name: str, value: object) -> Corruption:
    def action(f: h5py.File) -> None:
        f[obj].attrs[name] = value

    return _edit(action)


def _del_attr(obj: str, name: str) -> Corruption:
    def action(f: h5py.File) -> None:
        del f[obj].attrs[name]

    return _edit(action)


def _del(obj: str) -> Corruption:
    def action(f: h5py.File) -> None:
        del f[obj]

    return _edit(action)


def _move(src: str, dst: str) -> Corruption:
    def action(f: h5py.File) -> None:
        f.move(src, dst)

    return _edit(action)


def _link(obj: str, link: object) -> Corruption:
    def action(f: h5py.File) -> None:
        del f[obj]
        f[obj] = link

    return _edit(action)


def corruptions(path: str, n: int, seed: int = 0) -> list[tuple[str, Corruption]]:
    """At least ``n`` named corruptions of the session at ``path`` (deterministic in ``seed``)."""
    rng = np.random.default_rng(seed)
    size = os.path.getsize(path)
    chunks = _chunk_ranges(path)
    data = [(name, a, b) for name, a, b in chunks if "/trials/" in name]
    in_chunk = np.zeros(size, dtype=bool)
    for _, a, b in chunks:
        in_chunk[a:b] = True
    meta_offsets = np.flatnonzero(~in_chunk)
    tr = "/dynamic/trials/0003"
    st = "/static/trials/0002"
    out: list[tuple[str, Corruption]] = []

    fixed = [
        ("zero second half", _zero(size // 2, size)),
        ("zero first 4 KiB", _zero(0, 4096)),
        ("soft link trial", _link(tr, h5py.SoftLink("/nowhere"))),
        ("external link trial", _link(tr, h5py.ExternalLink("missing.h5", "/x"))),
        ("soft link dataset", _link(f"{tr}/x", h5py.SoftLink("/nowhere"))),
        ("external link dataset", _link(f"{st}/f_sensor", h5py.ExternalLink("no.h5", "/y"))),
        ("delete x", _del(f"{tr}/x")),
        ("delete u_pert", _del(f"{st}/u_pert")),
        ("rename f_sensor", _move(f"{tr}/f_sensor", f"{tr}/force")),
        ("rename trial", _move(tr, "/dynamic/trials/abcd")),
        ("delete /apparatus", _del("/apparatus")),
        ("delete /participant", _del("/participant")),
        ("delete /static", _del("/static")),
        ("delete attr onset", _del_attr(tr, "onset")),
        ("delete attr perturbed", _del_attr(st, "perturbed")),
        ("delete attr mode", _del_attr(tr, "mode")),
        ("delete attr posture", _del_attr(st, "posture")),
        ("delete attr sample_rate_hz", _del_attr("/", "sample_rate_hz")),
        ("delete attr format", _del_attr("/", "format")),
        ("delete attr M_adm", _del_attr("/apparatus", "M_adm")),
        ("delete attr l1", _del_attr("/participant", "l1")),
        ("trial is a dataset", _link(tr, np.zeros(3))),
        ("x wrong shape", _link(f"{tr}/x", np.zeros((10, 3)))),
        ("x as text", _edit(lambda f: _replace(f, f"{tr}/x", np.array([b"a", b"b"])))),
        ("x with NaN", _edit(lambda f: _poke(f, f"{tr}/x", np.nan))),
        ("x with inf", _edit(lambda f: _poke(f, f"{st}/x", np.inf))),
    ]
    for value in (1e-300, 0.0, -1000.0, np.inf, np.nan, 1e300, "fast"):
        fixed.append((f"sample_rate_hz = {value!r}", _set_attr("/", "sample_rate_hz", value)))
    for name, value in (
        ("onset", 10**9),
        ("onset", -5),
        ("onset", 2.5),
        ("perturbed", 7),
        ("mode", "sideways"),
        ("block", "x"),
        ("twin", 999),
        ("posture", np.array([np.nan, 0.0])),
    ):
        fixed.append((f"{name} = {value!r}", _set_attr(st, name, value)))
    for obj, name, value in (
        ("/participant", "l1", 0.0),
        ("/participant", "l1", -0.3),
        ("/participant", "l2", np.inf),
        ("/participant", "l2", 1e300),
        ("/participant", "shoulder", np.array([0.0, 1e300])),
        ("/apparatus", "M_adm", np.full((2, 2), np.nan)),
        ("/apparatus", "M_adm", np.eye(2) * 1e300),
        ("/apparatus", "D_adm", np.eye(3)),
        ("/apparatus", "force_delay_s", 1e300),
        ("/", "format_version", 99),
        ("/", "format", "other"),
        ("/", "participant", 5),
    ):
        fixed.append((f"{obj} {name} = {value!r}", _set_attr(obj, name, value)))
    out += fixed

    fractions = np.linspace(0.02, 0.98, 16)
    out += [(f"truncate at {f:.0%}", _truncate(int(size * f))) for f in fractions]
    out += [("truncate to 0", _truncate(0)), ("truncate to 100 B", _truncate(100))]
    while len(out) < n:
        kind = rng.integers(4)
        if kind == 0:  # a bit in sample data
            name, a, b = data[rng.integers(len(data))]
            offset = int(rng.integers(a, b))
            out.append((f"flip data {name} @{offset}", _flip(offset, int(rng.integers(8)))))
        elif kind == 1:  # a bit in metadata (object headers, B-trees, heaps, superblock)
            offset = int(meta_offsets[rng.integers(meta_offsets.size)])
            out.append((f"flip header @{offset}", _flip(offset, int(rng.integers(8)))))
        elif kind == 2:  # a bit anywhere
            offset = int(rng.integers(size))
            out.append((f"flip any @{offset}", _flip(offset, int(rng.integers(8)))))
        else:  # a zeroed range
            start = int(rng.integers(size))
            stop = min(size, start + int(rng.integers(16, 8192)))
            out.append((f"zero {start}..{stop}", _zero(start, stop)))
    return out


def _replace(f: h5py.File, name: str, data: np.ndarray) -> None:
    del f[name]
    f[name] = data


def _poke(f: h5py.File, name: str, value: float) -> None:
    data = f[name][()]
    data[len(data) // 2, 0] = value
    _replace(f, name, data)


def _recover(path: str, out: str) -> str | None:
    """Run ``recover_session``; the traceback if it failed other than cleanly, else None.

    A recovered file must read (and analyse, or fail with a clean error).
    """
    try:
        recover_session(path, out)
    except (SessionFormatError, SessionWriteError, FileExistsError):
        return None
    except Exception:
        return traceback.format_exc(limit=-3)
    try:
        estimates(out)
    except (SessionFormatError, ValueError):
        pass
    except Exception:
        return traceback.format_exc(limit=-3)
    finally:
        os.unlink(out)
    return None


@dataclass
class Outcome:
    name: str
    kind: str  # "clean", "unchanged", "traceback", "changed"
    detail: str


def run_one(
    intact: str, reference: np.ndarray, name: str, corrupt: Corruption, work: str
) -> Outcome:
    """Corrupt a copy of ``intact`` and classify what reading and analysing it does."""
    path = os.path.join(work, "corrupt.h5")
    shutil.copyfile(intact, path)
    corrupt(path)
    recovered = _recover(path, os.path.join(work, "recovered.h5"))
    if recovered is not None:
        os.unlink(path)
        return Outcome(name, "traceback", f"recover: {recovered}")
    try:
        with warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore", RuntimeWarning)
            values = estimates(path)
    except SessionFormatError as exc:
        return Outcome(name, "clean", str(exc))
    except ValueError as exc:
        return Outcome(name, "clean", f"ValueError: {exc}")
    except Exception:
        return Outcome(name, "traceback", traceback.format_exc(limit=-3))
    finally:
        os.unlink(path)
    same = values.shape == reference.shape and np.allclose(
        values, reference, rtol=1e-9, atol=0, equal_nan=True
    )
    return Outcome(name, "unchanged" if same else "changed", "" if same else str(values))


def run(n: int = 160, seed: int = 0, subset: int | None = None) -> list[Outcome]:
    """Build the session, generate ``n`` corruptions (or a seeded ``subset``), classify each."""
    with tempfile.TemporaryDirectory(prefix="hapticlab-corrupt-") as work:
        intact = make_session(work)
        reference = estimates(intact)
        cases = corruptions(intact, n, seed)
        if subset is not None and subset < len(cases):
            picks = np.random.default_rng(seed).choice(len(cases), subset, replace=False)
            cases = [cases[i] for i in sorted(picks)]
        return [run_one(intact, reference, name, c, work) for name, c in cases]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=160, help="corruptions (at least ~80 fixed ones)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--verbose", action="store_true", help="print every outcome")
    args = parser.parse_args()
    start = time.perf_counter()
    outcomes = run(args.n, args.seed)
    wall = time.perf_counter() - start
    counts = Counter(o.kind for o in outcomes)
    for o in outcomes:
        if args.verbose or o.kind in ("traceback", "changed"):
            print(f"[{o.kind}] {o.name}: {o.detail.strip().splitlines()[-1][:160]}")
    print(
        f"{len(outcomes)} corruptions in {wall:.0f} s: {counts['clean']} clean errors, "
        f"{counts['unchanged']} unchanged results, {counts['traceback']} tracebacks, "
        f"{counts['changed']} silently changed results"
    )


if __name__ == "__main__":
    main()
