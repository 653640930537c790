"""SampleRecorder: chunking, flushes, integrity, back-pressure, errors; the HDF5 sink."""

import signal
import subprocess
import sys
import textwrap
import threading
import time

import h5py
import numpy as np
import pytest

from hapticlab.clock import SimulatedClock
from hapticlab.control import ControlLoop
from hapticlab.session.recorder import (
    Channel,
    HDF5StreamSink,
    MemorySink,
    RecorderError,
    SampleRecorder,
    SampleSink,
)

CHANNELS = (Channel("t"), Channel("x", (2,)), Channel("k", (), np.int64))


def _sample(i):
    return (i * 0.25, (float(i), -float(i)), i)


def _check(data, n, first=0):
    idx = np.arange(first, first + n)
    np.testing.assert_array_equal(data["t"], idx * 0.25)
    np.testing.assert_array_equal(data["x"], np.stack([idx, -idx], axis=1).astype(float))
    np.testing.assert_array_equal(data["k"], idx)


class CountingSink(MemorySink):
    """A MemorySink that remembers the size of every chunk."""

    def __init__(self):
        super().__init__()
        self.sizes = []

    def write_chunk(self, arrays, n):
        self.sizes.append(n)
        super().write_chunk(arrays, n)


class BlockingSink(MemorySink):
    """A MemorySink whose writes wait for ``release``."""

    def __init__(self):
        super().__init__()
        self.release = threading.Event()

    def write_chunk(self, arrays, n):
        assert self.release.wait(10)
        super().write_chunk(arrays, n)


class FailingSink(MemorySink):
    """A MemorySink whose first chunk write fails."""

    def write_chunk(self, arrays, n):
        raise OSError("disk full")


def test_channel_normalises_shape_and_dtype():
    c = Channel("q", [2], "float32")
    assert c.shape == (2,) and c.dtype == np.dtype(np.float32)
    assert Channel("s").shape == () and Channel("s").dtype == np.dtype(np.float64)
    with pytest.raises(ValueError):
        Channel("a/b")
    assert isinstance(MemorySink(), SampleSink)


def test_full_chunks_and_partial_flush():
    sink = CountingSink()
    rec = SampleRecorder(sink, CHANNELS, chunk_samples=8, spare_chunks=2)
    for i in range(16):
        rec.write(_sample(i))
    rec.flush(wait=True)  # nothing partial: waits for the two full chunks
    assert sink.sizes == [8, 8]
    for i in range(16, 19):
        rec.write(_sample(i))
    assert rec.samples == 19
    rec.flush(wait=True)
    assert sink.sizes == [8, 8, 3]
    assert rec.samples_written == 19
    rec.write(_sample(19))
    rec.close(attrs={"trial": 3})
    assert sink.sizes == [8, 8, 3, 1]
    assert sink.closed and sink.attrs == {"trial": 3}
    _check(sink.data(), 20)
    rec.close()  # idempotent
    with pytest.raises(RecorderError, match="closed"):
        rec.write(_sample(20))


def test_integrity_across_many_chunks():
    channels = (Channel("a"), Channel("v", (3,)), Channel("m", (2, 2), np.int32))
    sink = MemorySink()
    n = 10_007
    rng = np.random.default_rng(0)
    a = rng.standard_normal(n)
    v = rng.standard_normal((n, 3))
    m = rng.integers(-1000, 1000, (n, 2, 2)).astype(np.int32)
    with SampleRecorder(sink, channels, chunk_samples=64, spare_chunks=2) as rec:
        for i in range(n):
            rec.write((a[i], v[i], m[i]))
            if i % 1000 == 999:
                rec.flush()  # partial chunks in between
    data = sink.data()
    np.testing.assert_array_equal(data["a"], a)
    np.testing.assert_array_equal(data["v"], v)
    np.testing.assert_array_equal(data["m"], m)
    assert data["m"].dtype == np.int32


def test_bad_sample_records_nothing():
    sink = MemorySink()
    with SampleRecorder(sink, CHANNELS, chunk_samples=4) as rec:
        rec.write(_sample(0))
        with pytest.raises(ValueError):
            rec.write((1.0, (1.0, 2.0)))  # one value missing
        with pytest.raises(ValueError):
            rec.write((1.0, (1.0, 2.0, 3.0), 1))  # wrong shape
        assert rec.samples == 1
        rec.write(_sample(1))
    _check(sink.data(), 2)


def test_slow_writer_allocates_extra_chunks_without_blocking():
    sink = BlockingSink()
    rec = SampleRecorder(sink, CHANNELS, chunk_samples=4, spare_chunks=1)
    for i in range(40):  # 10 full chunks while the writer is stuck on the first
        rec.write(_sample(i))
    assert rec.samples == 40
    assert rec.extra_chunks_allocated == 9  # 10 new chunks needed, 1 spare
    sink.release.set()
    rec.close()
    _check(sink.data(), 40)


def test_writer_error_surfaces_on_flush_write_and_close():
    sink = FailingSink()
    rec = SampleRecorder(sink, CHANNELS, chunk_samples=4)
    for i in range(4):
        rec.write(_sample(i))
    with pytest.raises(RecorderError) as info:
        rec.flush(wait=True)
    assert isinstance(info.value.__cause__, OSError)
    with pytest.raises(RecorderError):
        rec.write(_sample(4))
    with pytest.raises(RecorderError) as info:
        rec.close()
    assert isinstance(info.value.__cause__, OSError)
    assert sink.closed  # the sink is closed all the same


def test_writer_error_surfaces_on_next_write():
    rec = SampleRecorder(FailingSink(), CHANNELS, chunk_samples=2)
    with pytest.raises(RecorderError, match="disk full"):
        for i in range(100_000):
            rec.write(_sample(i))
            if i % 2:
                time.sleep(0.001)  # let the writer run
    with pytest.raises(RecorderError):
        rec.close()


def test_sink_open_failure_raises_at_construction(tmp_path):
    path = tmp_path / "s.h5"
    with h5py.File(path, "w") as f:
        f.create_dataset("trial/t", data=[1.0])
    with pytest.raises(RecorderError) as info:
        SampleRecorder(HDF5StreamSink(path, "trial"), CHANNELS)
    assert isinstance(info.value.__cause__, ValueError)
    with h5py.File(path, "r") as f:  # the file was closed again
        assert list(f["trial"]) == ["t"]


def test_hdf5_sink_appends_and_stores_attrs(tmp_path):
    path = tmp_path / "session.h5"
    with h5py.File(path, "w") as f:
        f.attrs["format"] = "keep me"
    rec = SampleRecorder(HDF5StreamSink(path, "trials/0001/samples"), CHANNELS, chunk_samples=16)
    for i in range(40):
        rec.write(_sample(i))
    rec.flush(wait=True)
    with h5py.File(path, "r") as f:  # readable while recording: all flushed samples there
        assert f["trials/0001/samples/t"].shape == (40,)
    for i in range(40, 45):
        rec.write(_sample(i))
    rec.close(attrs={"rate_hz": 4000.0, "mode": "admittance"})
    with h5py.File(path, "r") as f:
        assert f.attrs["format"] == "keep me"
        g = f["trials/0001/samples"]
        _check({name: g[name][()] for name in ("t", "x", "k")}, 45)
        assert g["x"].maxshape == (None, 2)
        assert g["t"].maxshape == (None,)
        assert g["t"].dtype == np.float64 and g["k"].dtype == np.int64
        assert g["x"].chunks is not None
        assert g.attrs["rate_hz"] == 4000.0
        assert g.attrs["mode"] == "admittance"


def test_hdf5_sink_on_an_open_group(tmp_path):
    path = tmp_path / "session.h5"
    with h5py.File(path, "w") as f:
        sink = HDF5StreamSink(f.create_group("session"), "trial_0002")
        with SampleRecorder(sink, CHANNELS, chunk_samples=7) as rec:
            for i in range(30):
                rec.write(_sample(i))
        assert f.id.valid  # the owner's file stays open
        with sink.lock:
            f.attrs["after"] = 1
        g = f["session/trial_0002"]
        _check({name: g[name][()] for name in ("t", "x", "k")}, 30)


def test_loop_records_its_timestamps(tmp_path):
    path = tmp_path / "run.h5"
    loop = ControlLoop(SimulatedClock(), 4000.0)
    rec = SampleRecorder(HDF5StreamSink(path, "run"), (Channel("t"), Channel("k", (), np.int64)))

    def step(k, t):
        rec.write((t, k))
        return True

    timing = loop.run(step, duration_s=1.5)
    rec.close(attrs=timing.as_attrs(prefix="loop_"))
    with h5py.File(path, "r") as f:
        np.testing.assert_array_equal(f["run/t"][()], np.arange(6000) / 4000.0)
        assert f["run"].attrs["loop_cycles"] == 6000
        assert f["run"].attrs["loop_clock"] == "simulated"


CRASH_SCRIPT = textwrap.dedent(
    """
    import os, signal, sys
    import numpy as np
    from hapticlab.session.recorder import Channel, HDF5StreamSink, SampleRecorder

    channels = (Channel("t"), Channel("x", (2,)), Channel("k", (), np.int64))
    rec = SampleRecorder(HDF5StreamSink(sys.argv[1], "crash"), channels, chunk_samples=100)
    for i in range(350):
        rec.write((i * 0.25, (float(i), -float(i)), i))
    rec.flush(wait=True)
    print("flushed", flush=True)
    for i in range(350, 420):
        rec.write((i * 0.25, (float(i), -float(i)), i))
    os.kill(os.getpid(), signal.SIGKILL)
    """
)


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs SIGKILL")
def test_hdf5_sink_survives_a_kill(tmp_path):
    path = tmp_path / "crash.h5"
    proc = subprocess.run(
        [sys.executable, "-c", CRASH_SCRIPT, str(path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    assert "flushed" in proc.stdout
    with h5py.File(path, "r") as f:
        g = f["crash"]
        # every flushed sample; the 70 after the flush never filled a chunk
        assert [g[name].shape[0] for name in ("t", "x", "k")] == [350, 350, 350]
        _check({name: g[name][()] for name in ("t", "x", "k")}, 350)
