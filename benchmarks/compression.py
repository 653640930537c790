"""Benchmark: a session file's size, write cost and read time under each HDF5 filter.

Rewrites every dataset of a session file (trial samples, raw streams, loop
timing, events, trial list) into a new file with one filter set, keeping the
groups, attributes and chunk shapes of the original (a raw stream's chunks
are the recorder's, about 64 KiB; a trial's are h5py's automatic ones), and
the Fletcher32 checksum wherever the original has it (HDF5 runs it after the
compressor, so it covers the bytes on disk). For each filter it prints

- the file size (MB) and the ratio to the original;
- the write cost: wall time of ``create_dataset``/slice writes per recorded
  sample of the raw stream (ns), the datasets written chunk by chunk as the
  recorder writes them;
- the read time of every dataset (s) and of ``read_session`` (the trials the
  analysis reads), from a file just written (in the page cache, as the
  original is after one read).

The rewritten file is a valid session file (``hapticlab info``, ``analyze``
read it). ``--keep DIR`` keeps the rewritten files.

``--quantise`` also rounds each dataset that the format quantises (decision D65,
``hapticlab.session.quantise``) to its step, as the writers do: run it on a file
written before D65 to compare the sizes with and without the steps on the same
data, then ``hapticlab analyze`` both kept files to compare the estimates.

Usage:  python benchmarks/compression.py SESSION.h5 [--filters none,gzip1,lzf,...]
                                                    [--quantise] [--keep DIR]
Filters: none, lzf, gzipN (N = 1..9), blosc-lz4, blosc-zstd (need hdf5plugin);
all with the byte shuffle except none.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

from hapticlab.apparatus.manipulandum import RECORD_CHANNELS
from hapticlab.session import read_session
from hapticlab.session.quantise import DURATION_STEP, MARKER_STEP, STEP_ATTR, TRIAL_STEPS, quantise
from hapticlab.session.reader import CRC_ATTR, data_crc32
from hapticlab.session.recorder import HDF5StreamSink


def format_step(path: str) -> float | tuple[float, ...] | None:
    """The step with which the format's writers store the dataset at ``path`` (or None)."""
    parts = path.strip("/").split("/")
    name = parts[-1]
    if parts[0] == "raw" and len(parts) == 4 and parts[2] == "samples":
        return next((c.step for c in RECORD_CHANNELS if c.name == name), None)
    if parts[0] == "raw" and len(parts) == 4 and parts[2:] == ["markers", "markers"]:
        return MARKER_STEP
    if parts[0] == "raw" and "loop_timing" in parts and name == "compute":
        return DURATION_STEP
    if parts[0] in ("static", "dynamic") and len(parts) == 4 and parts[1] == "trials":
        return TRIAL_STEPS.get(name)
    return None


def filter_kwargs(name: str) -> dict:
    """``create_dataset`` keyword arguments of a filter name (see the module docstring)."""
    if name == "none":
        return {}
    if name == "lzf":
        return {"compression": "lzf", "shuffle": True}
    if name.startswith("gzip"):
        return {"compression": "gzip", "compression_opts": int(name[4:] or 4), "shuffle": True}
    if name.startswith("blosc-"):
        import hdf5plugin  # only for these filters

        return dict(hdf5plugin.Blosc(cname=name[6:], clevel=5, shuffle=hdf5plugin.Blosc.SHUFFLE))
    raise ValueError(f"unknown filter {name!r}")


def _copy_attrs(src: h5py.HLObject, dst: h5py.HLObject) -> None:
    for key, value in src.attrs.items():
        dst.attrs[key] = value


def _read_dataset(_: str, obj: h5py.HLObject) -> None:
    """Read a dataset whole (``visititems`` stops at a callback that returns a value)."""
    if isinstance(obj, h5py.Dataset):
        obj[()]


def rewrite(src_path: Path, dst_path: Path, name: str, steps: bool = False) -> dict[str, float]:
    """Copy ``src_path`` to ``dst_path`` with filter ``name`` (and the format's steps)."""
    kwargs = filter_kwargs(name)
    write_s = 0.0
    raw_samples = 0
    with h5py.File(src_path, "r") as src, h5py.File(dst_path, "w") as dst:
        _copy_attrs(src, dst)

        def copy(group: h5py.Group, out: h5py.Group) -> None:
            nonlocal write_s, raw_samples
            for key, obj in group.items():
                if isinstance(obj, h5py.Group):
                    sub = out.create_group(key)
                    _copy_attrs(obj, sub)
                    copy(obj, sub)
                    continue
                data = obj[()]
                step = format_step(obj.name) if steps else None
                if step is not None:
                    data = quantise(data, step)
                string = h5py.check_string_dtype(obj.dtype) is not None
                extra: dict = {} if string or data.size == 0 else dict(kwargs)
                if obj.fletcher32 and data.size:
                    extra["fletcher32"] = True
                streamed = obj.maxshape is not None and obj.maxshape[0] is None
                t0 = time.perf_counter()
                if streamed and obj.chunks is not None and data.size:
                    rows = obj.chunks[0]
                    ds = out.create_dataset(
                        key,
                        shape=(0, *obj.shape[1:]),
                        maxshape=obj.maxshape,
                        dtype=obj.dtype,
                        chunks=obj.chunks,
                        **extra,
                    )
                    for start in range(0, data.shape[0], rows):
                        part = data[start : start + rows]
                        ds.resize(start + part.shape[0], axis=0)
                        ds[start:] = part
                else:
                    ds = out.create_dataset(key, data=data, dtype=obj.dtype, **extra)
                elapsed = time.perf_counter() - t0
                if "/raw/" in obj.name and "/samples/" in obj.name:
                    write_s += elapsed
                    if key == "t":
                        raw_samples += data.shape[0]
                _copy_attrs(obj, ds)
                if step is not None:
                    ds.attrs[STEP_ATTR] = step
                    if CRC_ATTR in ds.attrs:
                        ds.attrs[CRC_ATTR] = np.uint32(data_crc32(np.ascontiguousarray(data)))

        copy(src, dst)
    t0 = time.perf_counter()
    with h5py.File(dst_path, "r") as f:
        f.visititems(_read_dataset)
    read_all = time.perf_counter() - t0
    t0 = time.perf_counter()
    read_session(dst_path, with_truth=False)
    read_trials = time.perf_counter() - t0
    return {
        "mb": os.path.getsize(dst_path) / 1e6,
        "raw_write_ns": 1e9 * write_s / max(raw_samples, 1),
        "read_all_s": read_all,
        "read_session_s": read_trials,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("session", type=Path)
    parser.add_argument("--filters", default="none,lzf,gzip1,gzip4,blosc-lz4,blosc-zstd")
    parser.add_argument("--keep", type=Path, metavar="DIR", help="keep the rewritten files here")
    parser.add_argument("--quantise", action="store_true", help="round to the format's steps")
    args = parser.parse_args()
    original = os.path.getsize(args.session) / 1e6
    print(f"{args.session}: {original:.1f} MB; raw-stream chunks {HDF5StreamSink.CHUNK_BYTES} B")
    print(f"{'filter':12}{'MB':>9}{'ratio':>8}{'write ns/sample':>17}{'read all s':>12}")
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.filters.split(","):
            label = name + ("+q" if args.quantise else "")
            out = (args.keep or Path(tmp)) / f"{args.session.stem}_{label}.h5"
            r = rewrite(args.session, out, name, steps=args.quantise)
            print(
                f"{label:12}{r['mb']:>9.1f}{original / r['mb']:>8.2f}{r['raw_write_ns']:>17.0f}"
                f"{r['read_all_s']:>12.2f}   read_session {r['read_session_s']:.2f} s"
            )
            if args.keep is None:
                out.unlink()


if __name__ == "__main__":
    main()
