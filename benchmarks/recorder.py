"""Benchmark: cost of SampleRecorder.write() in the loop and the writer thread's throughput.

A sample has 10 channels: 4 scalars and 6 two-vectors (16 values, the size of
a 2-DoF rig's sample: time, stage position/velocity/force, sensor force,
perturbation, ...), chunks of ``--chunk`` samples.

Prints
- the median cost of one ``write()`` (µs) into a sink that discards the
  chunks, so that nothing competes for the GIL: from batches of 256 calls
  (and the 99th percentile over batches), and from single timed calls;
- the same cost inside a 4 kHz :class:`ControlLoop` on the real clock for 1 s
  while the writer streams to HDF5 (the loop's compute p50/p99/max);
- the HDF5 writer's throughput: samples per second of time spent in the
  sink's ``write_chunk`` (resize, write, ``H5Fflush``), and end to end
  (writing as fast as possible until ``close()`` returns) into a file in a
  temporary directory.

``--session-filters`` writes the HDF5 datasets as a session's raw stream is
written: with the format's compression (``hapticlab.session.model.COMPRESSION``)
and the Fletcher32 checksum, instead of plain chunks.

``--manipulandum`` records the manipulandum's own channels (``RECORD_CHANNELS``,
with their storage steps) filled with a session-like signal: a 1 Hz reach of
0.25 m in position and velocity plus the encoders' and the sensor's noise (wrench
noise SD 0.65 / 0.69 / 0.05 N and 0.035 / 0.033 / 0.005 N m, as the simulated
sensor's). ``--no-quantise`` records the same channels without their steps (the
values as measured, as before decision D65): the two give the writer's cost and the
stream's size with and without quantisation.

Usage:  python benchmarks/recorder.py [--samples 200000] [--chunk 4096] [--session-filters]
                                      [--manipulandum [--no-quantise]]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from hapticlab.apparatus.manipulandum import RECORD_CHANNELS
from hapticlab.clock import RealTimeClock
from hapticlab.control import ControlLoop
from hapticlab.session import Channel, HDF5StreamSink, SampleRecorder
from hapticlab.session.model import COMPRESSION

CHANNELS = (
    Channel("t"),
    Channel("phase"),
    Channel("u_pert_norm"),
    Channel("flag", (), np.int8),
    Channel("x", (2,)),
    Channel("xd", (2,)),
    Channel("f_stage", (2,)),
    Channel("f_sensor", (2,)),
    Channel("u_pert", (2,)),
    Channel("x_des", (2,)),
)


class NullSink:
    """Accepts chunks and discards them."""

    def open(self, channels):  # type: ignore[no-untyped-def]
        pass

    def write_chunk(self, arrays, n):  # type: ignore[no-untyped-def]
        pass

    def close(self, attrs):  # type: ignore[no-untyped-def]
        pass


class TimedSink(HDF5StreamSink):
    """An HDF5StreamSink that adds up the time spent writing chunks."""

    def __init__(self, *args: object) -> None:
        super().__init__(*args)  # type: ignore[arg-type]
        self.write_s = 0.0

    def write_chunk(self, arrays, n):  # type: ignore[no-untyped-def]
        t0 = time.perf_counter()
        super().write_chunk(arrays, n)
        self.write_s += time.perf_counter() - t0


def _values(i: int) -> list[object]:
    v = np.array([0.1 * i, -0.1 * i])
    return [i * 2.5e-4, 0.5, 0.0, 1, v, v, v, v, v, v]


WRENCH_NOISE_SD = np.array([0.65, 0.69, 0.05, 0.035, 0.033, 0.005])


def manipulandum_rows(samples: int, seed: int = 0) -> list[list[object]]:
    """Session-like samples of ``RECORD_CHANNELS`` (see the module docstring), one list each."""
    rng = np.random.default_rng(seed)
    t = np.arange(samples) * 2.5e-4
    phase = 2 * np.pi * t
    x = np.stack([0.4 + 0.125 * np.sin(phase), 0.3 + 0.0 * t], axis=1)
    x = np.round(x / 1e-6) * 1e-6
    v = np.stack([0.125 * 2 * np.pi * np.cos(phase), 0.0 * t], axis=1) + rng.normal(
        0, 1e-4, x.shape
    )
    wrench = rng.normal(0.0, WRENCH_NOISE_SD, (samples, 6)) + np.array([2.0, -1.0, 0, 0, 0, 0])
    u = np.zeros((samples, 2))
    return [[t[i], x[i], v[i], x[i], v[i], wrench[i], u[i], 3, i] for i in range(samples)]


def channels_and_rows(args: argparse.Namespace, samples: int) -> tuple[tuple, list | None]:
    """The channels to record and, with ``--manipulandum``, the rows to record."""
    if not args.manipulandum:
        return CHANNELS, None
    channels = RECORD_CHANNELS
    if args.no_quantise:
        channels = tuple(dataclasses.replace(c, step=None) for c in channels)
    return channels, manipulandum_rows(samples)


def bench_write_cost(samples: int, chunk: int) -> dict[str, float]:
    sink = NullSink()
    values = _values(1)
    batch = 256
    per_write = []
    single = []
    perf = time.perf_counter_ns
    with SampleRecorder(sink, CHANNELS, chunk_samples=chunk) as rec:
        write = rec.write
        for _ in range(samples // batch):
            t0 = perf()
            for _ in range(batch):
                write(values)
            per_write.append((perf() - t0) / batch / 1e3)
        overhead = statistics.median(perf() - perf() for _ in range(1000))
        for _ in range(20_000):
            t0 = perf()
            write(values)
            single.append((perf() - t0 - overhead) / 1e3)
        extra = rec.extra_chunks_allocated
    return {
        "median_us": statistics.median(per_write),
        "p99_us": float(np.percentile(per_write, 99)),
        "single_median_us": statistics.median(single),
        "extra_chunks": extra,
    }


class SessionFilters(HDF5StreamSink):
    """An HDF5StreamSink with the filters of a session's raw stream."""

    FLETCHER32 = True
    COMPRESSION = COMPRESSION


class TimedSessionSink(SessionFilters, TimedSink):
    """A TimedSink with the filters of a session's raw stream."""


def bench_in_loop(path: Path, chunk: int, sink_class: type = HDF5StreamSink) -> dict[str, float]:
    values = _values(1)
    with SampleRecorder(sink_class(path, "loop"), CHANNELS, chunk_samples=chunk) as rec:
        write = rec.write

        def step(k: int, t: float) -> bool:
            write(values)
            return True

        timing = ControlLoop(RealTimeClock(), 4000.0).run(step, duration_s=1.0)
    return {
        "p50_us": timing.compute_us_p50,
        "p99_us": timing.compute_us_p99,
        "max_us": timing.compute_us_max,
        "cycles": timing.cycles,
    }


def bench_throughput(
    path: Path,
    samples: int,
    chunk: int,
    sink_class: type = TimedSink,
    channels: tuple = CHANNELS,
    rows: list | None = None,
) -> dict[str, float]:
    sink = sink_class(path, "throughput")
    values = _values(1)
    t0 = time.perf_counter()
    rec = SampleRecorder(sink, channels, chunk_samples=chunk)
    if rows is None:
        for _ in range(samples):
            rec.write(values)
    else:
        for row in rows:
            rec.write(row)
    rec.close()
    elapsed = time.perf_counter() - t0
    return {
        "writer_samples_per_s": samples / sink.write_s,
        "end_to_end_samples_per_s": samples / elapsed,
        "extra_chunks": rec.extra_chunks_allocated,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=200_000)
    parser.add_argument("--chunk", type=int, default=4096)
    parser.add_argument(
        "--session-filters", action="store_true", help="compression and Fletcher32, as a session"
    )
    parser.add_argument(
        "--manipulandum",
        action="store_true",
        help="the manipulandum's channels, a session's signal",
    )
    parser.add_argument(
        "--no-quantise", action="store_true", help="with --manipulandum: the channels without steps"
    )
    args = parser.parse_args()
    channels, rows = channels_and_rows(args, args.samples)
    loop_sink = SessionFilters if args.session_filters else HDF5StreamSink
    timed_sink = TimedSessionSink if args.session_filters else TimedSink
    with tempfile.TemporaryDirectory() as tmp:
        cost = bench_write_cost(args.samples, args.chunk)
        loop = bench_in_loop(Path(tmp) / "loop.h5", args.chunk, loop_sink)
        thr = bench_throughput(
            Path(tmp) / "throughput.h5", args.samples, args.chunk, timed_sink, channels, rows
        )
        size = (Path(tmp) / "throughput.h5").stat().st_size
    filters = "session filters (compression, Fletcher32)" if args.session_filters else "plain"
    what = "the manipulandum's" if args.manipulandum else "16 values"
    if args.manipulandum:
        what += " (without steps)" if args.no_quantise else " (with their steps)"
    print(f"writer channels: {len(channels)}, {what}; chunk {args.chunk} samples; {filters}")
    print(
        f"write(): median {cost['median_us']:.2f} µs per call (batches of 256), "
        f"p99 over batches {cost['p99_us']:.2f} µs, single-call median "
        f"{cost['single_median_us']:.2f} µs"
    )
    print(
        f"write() in a 4 kHz loop streaming to HDF5: p50 {loop['p50_us']:.2f} µs, "
        f"p99 {loop['p99_us']:.2f} µs, max {loop['max_us']:.1f} µs ({loop['cycles']} cycles)"
    )
    print(
        f"writer: {thr['writer_samples_per_s']:,.0f} samples/s in write_chunk; "
        f"end to end {thr['end_to_end_samples_per_s']:,.0f} samples/s "
        f"({args.samples} samples; extra chunks {thr['extra_chunks']}); file {size / 1e6:.1f} MB"
    )


if __name__ == "__main__":
    main()
