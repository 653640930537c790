"""Record samples in the control loop; write them to disk on a separate thread.

:meth:`SampleRecorder.write` copies one sample into a preallocated chunk (one
NumPy assignment of the sample into a row of a structured array, no
allocation, no I/O); :meth:`SampleRecorder.write_packed` copies a sample
that its producer keeps as one float64 row (every channel's values in channel
order) into a float64 chunk, and the writer thread converts the chunk to the
channels' types. A full chunk is
queued for a writer thread, which hands it to a :class:`SampleSink` and
returns it to a pool of spare chunks. If the writer falls behind and the pool
is empty, a new chunk is allocated (counted in
:attr:`SampleRecorder.extra_chunks_allocated`): the loop never blocks and no
sample is dropped. Errors of the writer thread are raised, as
:class:`RecorderError`, by the next ``write``/``flush``/``close``.

Sinks: :class:`MemorySink` (in memory) and :class:`HDF5StreamSink`
(appendable HDF5 datasets, flushed to the OS after every chunk so a crash
keeps everything written). See ``docs/control-loop.md``.
"""

from __future__ import annotations

import math
import os
import queue
import threading
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Protocol, runtime_checkable

import h5py
import numpy as np
from numpy.typing import DTypeLike

from .quantise import STEP_ATTR, check_step, quantise


def normal_scheduling_for_this_thread() -> None:
    """Put the calling thread under ``SCHED_OTHER`` if it runs real-time.

    Lowering one's own policy needs no privilege. Used by helper threads that
    must never compete with the control loop. Never raises.
    """
    try:
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError):
        pass


class RecorderError(RuntimeError):
    """The recorder failed (the writer thread's exception is the ``__cause__``) or is closed."""


@dataclass(frozen=True)
class Channel:
    """One recorded quantity.

    Attributes
    ----------
    name : str
        Dataset name (no ``/``).
    shape : tuple of int
        Shape of one sample, ``()`` for a scalar.
    dtype : numpy dtype
        Storage type (default float64; normalised to a ``numpy.dtype``).
    step : float, tuple of float or None
        Storage resolution: an HDF5 sink rounds the values to multiples of this power of
        two (one, or one per element of the last axis) and stores it in the dataset's
        ``quantisation_step`` attribute (:mod:`hapticlab.session.quantise`). None: the
        values as recorded.
    """

    name: str
    shape: tuple[int, ...] = ()
    dtype: DTypeLike = np.float64
    step: float | tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if not self.name or "/" in self.name or self.name in (".", ".."):
            raise ValueError(f"invalid channel name {self.name!r}")
        shape = (int(self.shape),) if np.isscalar(self.shape) else tuple(map(int, self.shape))
        if any(s < 0 for s in shape):
            raise ValueError(f"channel {self.name!r}: negative dimension in {shape}")
        object.__setattr__(self, "shape", shape)
        object.__setattr__(self, "dtype", np.dtype(self.dtype))
        if self.step is not None:
            if self.dtype.kind != "f":
                raise ValueError(f"channel {self.name!r}: a step needs a float dtype")
            steps = check_step(self.step)
            if len(steps) not in (1, shape[-1] if shape else 1):
                raise ValueError(
                    f"channel {self.name!r}: {len(steps)} steps for samples of shape {shape}"
                )
            object.__setattr__(self, "step", steps[0] if len(steps) == 1 else steps)


@runtime_checkable
class SampleSink(Protocol):
    """Where the writer thread puts chunks. All calls come from the writer thread."""

    def open(self, channels: Sequence[Channel]) -> None:
        """Prepare to receive ``channels`` (called once, before any chunk)."""
        ...

    def write_chunk(self, arrays: Mapping[str, np.ndarray], n: int) -> None:
        """Store the first ``n`` rows of each array (keyed by channel name).

        The arrays are reused once this returns: copy what must be kept.
        """
        ...

    def close(self, attrs: Mapping[str, Any]) -> None:
        """Store ``attrs`` and release resources (called once, last)."""
        ...


class MemorySink:
    """Keep the chunks in memory; :meth:`data` concatenates them."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.channels: tuple[Channel, ...] = ()
        self.attrs: dict[str, Any] = {}
        self.closed = False
        self._parts: dict[str, list[np.ndarray]] = {}

    def open(self, channels: Sequence[Channel]) -> None:
        with self.lock:
            self.channels = tuple(channels)
            self._parts = {c.name: [] for c in self.channels}

    def write_chunk(self, arrays: Mapping[str, np.ndarray], n: int) -> None:
        with self.lock:
            for name, parts in self._parts.items():
                parts.append(arrays[name][:n].copy())

    def close(self, attrs: Mapping[str, Any]) -> None:
        with self.lock:
            self.attrs = dict(attrs)
            self.closed = True

    def data(self) -> dict[str, np.ndarray]:
        """Everything written so far: channel name -> array of shape (samples, *shape)."""
        with self.lock:
            out = {}
            for c in self.channels:
                parts = self._parts[c.name]
                out[c.name] = (
                    np.concatenate(parts) if parts else np.empty((0, *c.shape), dtype=c.dtype)
                )
            return out


class HDF5StreamSink:
    """Append chunks to resizable HDF5 datasets ``group/<channel name>``.

    Each dataset has shape ``(samples, *channel.shape)``, the channel's dtype,
    ``maxshape (None, *shape)`` and HDF5 chunks of about 64 KiB. After every
    chunk the file is flushed (``H5Fflush``: the data reaches the operating
    system, so it survives the process being killed; not an ``fsync``, so not
    a power cut). The group's attributes are set at :meth:`close`.

    Parameters
    ----------
    target : str, os.PathLike or h5py.Group
        A file path, opened in append mode (``"a"``) by :meth:`open` and closed
        by :meth:`close`; or an open group (or file) of a file opened for
        writing, which stays open.
    group : str
        Path of the group, relative to ``target``; created if missing. Its
        datasets must not exist yet.

    Notes
    -----
    h5py objects must not be used from two threads at once. All h5py calls of
    this sink run on the recorder's writer thread, each holding
    :attr:`lock`; while the recorder is open, the owner of the file must not
    touch it, or must hold ``sink.lock`` while doing so.
    """

    CHUNK_BYTES = 64 * 1024
    FLETCHER32 = False
    """Whether every dataset carries HDF5's Fletcher32 checksum filter."""
    COMPRESSION: Mapping[str, Any] = {}
    """HDF5 filter keywords of every dataset (``compression``, ``shuffle``, ...); none here."""

    def __init__(self, target: str | os.PathLike[str] | h5py.Group, group: str) -> None:
        if not group or not str(group).strip("/"):
            raise ValueError(f"group must name a group below the target, got {group!r}")
        self.target = target
        self.group_name = str(group)
        self.lock = threading.RLock()
        self.samples = 0
        self._file: h5py.File | None = None
        self._owns_file = False
        self._group: h5py.Group | None = None
        self._datasets: dict[str, h5py.Dataset] = {}
        self._steps: dict[str, float | tuple[float, ...]] = {}
        self._scratch: dict[str, np.ndarray] = {}  # the rounded chunk of a quantised channel

    def open(self, channels: Sequence[Channel]) -> None:
        with self.lock:
            if isinstance(self.target, h5py.Group):
                root = self.target
                self._file = root.file
            else:
                self._file = h5py.File(self.target, "a")
                self._owns_file = True
                root = self._file
            try:
                grp = root.require_group(self.group_name)
                for c in channels:
                    if c.name in grp:
                        raise ValueError(f"{grp.name}/{c.name} exists already")
                for c in channels:
                    row_bytes = c.dtype.itemsize * max(1, math.prod(c.shape))
                    rows = max(1, self.CHUNK_BYTES // row_bytes)
                    self._datasets[c.name] = grp.create_dataset(
                        c.name,
                        shape=(0, *c.shape),
                        maxshape=(None, *c.shape),
                        dtype=c.dtype,
                        chunks=(rows, *(max(1, s) for s in c.shape)),
                        fletcher32=self.FLETCHER32,
                        **self.COMPRESSION,
                    )
                    if c.step is not None:
                        self._datasets[c.name].attrs[STEP_ATTR] = np.asarray(c.step, np.float64)
                        self._steps[c.name] = c.step
                        self._scratch[c.name] = np.empty((0, *c.shape), c.dtype)
                self._group = grp
                self._flush()
            except BaseException:
                self._release()
                raise

    def write_chunk(self, arrays: Mapping[str, np.ndarray], n: int) -> None:
        with self.lock:
            if self._file is None:
                raise RuntimeError("HDF5StreamSink is not open")
            start = self.samples
            for name, ds in self._datasets.items():
                ds.resize(start + n, axis=0)
                values = arrays[name][:n]
                step = self._steps.get(name)
                if step is not None:
                    scratch = self._scratch[name]
                    if scratch.shape[0] < n:
                        scratch = np.empty((n, *scratch.shape[1:]), scratch.dtype)
                        self._scratch[name] = scratch
                    values = quantise(values, step, out=scratch[:n])
                ds[start : start + n] = values
            self.samples = start + n
            self._file.flush()

    def close(self, attrs: Mapping[str, Any]) -> None:
        with self.lock:
            try:
                if self._group is not None:
                    for key, value in attrs.items():
                        self._group.attrs[key] = value
                if self._file is not None:
                    self._file.flush()
            finally:
                self._release()

    def _flush(self) -> None:
        """Flush the file (a subclass may guard it)."""
        self._file.flush()

    def _release(self) -> None:
        if self._owns_file and self._file is not None:
            self._file.close()
        self._file = None
        self._owns_file = False
        self._group = None
        self._datasets = {}
        self._steps = {}
        self._scratch = {}


class _Chunk:
    """Preallocated storage for ``size`` samples of every channel.

    One structured array, a field per channel, so that a sample is stored by
    one assignment (``rows[i] = values``: NumPy converts each value to its
    field's dtype, as a per-channel assignment would); ``by_name`` holds the
    fields as arrays of shape ``(size, *channel.shape)`` (strided views).
    """

    __slots__ = ("rows", "by_name", "flat", "packed")

    def __init__(self, channels: Sequence[Channel], size: int) -> None:
        self.rows = np.empty(size, dtype=[(c.name, c.dtype, c.shape) for c in channels])
        self.by_name = {c.name: self.rows[c.name] for c in channels}
        self.flat: np.ndarray | None = None
        """Samples written packed (float64, one row each), converted by the writer."""
        self.packed = False

    def unpack(self, channels: Sequence[Channel], n: int) -> None:
        """Convert the first ``n`` packed rows into the channels' fields (their types)."""
        a = 0
        flat = self.flat
        for c in channels:
            width = math.prod(c.shape)
            self.by_name[c.name][:n] = flat[:n, a : a + width].reshape((n, *c.shape))
            a += width
        self.packed = False


_CHUNK, _SYNC, _CLOSE = 0, 1, 2


class SampleRecorder:
    """Buffer samples from the control loop and write them on a background thread.

    Parameters
    ----------
    sink : SampleSink
        Receives the chunks; opened (on the writer thread) before this returns.
    channels : sequence of Channel
        The recorded quantities, in the order :meth:`write` takes them.
    chunk_samples : int
        Samples per chunk.
    spare_chunks : int
        Chunks preallocated besides the one being filled.

    Raises
    ------
    RecorderError
        If the sink fails to open (the cause is chained).

    Notes
    -----
    ``write``, ``flush`` and ``close`` must be called from one thread (the
    loop's). Memory: ``(1 + spare_chunks) * chunk_samples`` samples
    preallocated, plus any extra chunks.
    """

    def __init__(
        self,
        sink: SampleSink,
        channels: Sequence[Channel],
        chunk_samples: int = 4096,
        spare_chunks: int = 4,
    ) -> None:
        channels = tuple(channels)
        if not channels:
            raise ValueError("at least one channel is needed")
        names = [c.name for c in channels]
        if len(set(names)) != len(names):
            raise ValueError(f"duplicate channel names in {names}")
        if chunk_samples < 1:
            raise ValueError(f"chunk_samples must be >= 1, got {chunk_samples}")
        if spare_chunks < 0:
            raise ValueError(f"spare_chunks must be >= 0, got {spare_chunks}")
        self.sink = sink
        self.channels = channels
        self.chunk_samples = int(chunk_samples)
        self._pool: deque[_Chunk] = deque(
            _Chunk(channels, self.chunk_samples) for _ in range(spare_chunks)
        )
        self._chunk = _Chunk(channels, self.chunk_samples)
        self._rows = self._chunk.rows
        self._width = len(channels)
        self.packed_width = sum(math.prod(c.shape) for c in channels)
        """Values of a packed sample (:meth:`write_packed`)."""
        self._flat: np.ndarray | None = None
        self._i = 0
        self._submitted = 0  # samples in chunks handed to the writer
        self._extra = 0
        self._samples_written = 0
        self._error: BaseException | None = None
        self._closed = False
        self._queue: queue.SimpleQueue[tuple[int, Any, int, threading.Event | None]] = (
            queue.SimpleQueue()
        )
        opened = threading.Event()
        self._thread = threading.Thread(
            target=self._writer, args=(opened,), name="hapticlab-recorder", daemon=True
        )
        self._thread.start()
        opened.wait()
        if self._error is not None:
            self._thread.join()
            self._closed = True
            raise RecorderError(f"the sink failed to open: {self._error!r}") from self._error

    # -- hot path -----------------------------------------------------------------

    def write(self, values: Sequence[Any]) -> None:
        """Record one sample: ``values`` in channel order (scalars or arrays).

        Raises
        ------
        RecorderError
            If the writer thread failed or the recorder is closed.
        ValueError
            If a value does not fit its channel or the count is wrong (nothing
            is recorded then).
        """
        if self._error is not None or self._closed:
            self._raise_state()
        i = self._i
        if len(values) != self._width:
            raise ValueError(f"a sample has {self._width} values, got {len(values)}")
        if self._chunk.packed:
            raise ValueError("this chunk holds packed samples: use write_packed")
        self._rows[i] = tuple(values)
        i += 1
        if i == self.chunk_samples:
            self._submit(i, None)
        else:
            self._i = i

    def write_packed(self, row: np.ndarray) -> None:
        """Record one sample given as one float64 row of :attr:`packed_width` values:
        every channel's values in channel order, flattened (C order).

        The cheap form of :meth:`write` for a producer that keeps its sample in one
        array (the manipulandum): one row copy; the writer thread converts the
        chunk to the channels' types, as :meth:`write` would have (integers must
        be exact in float64). Samples of one chunk are all packed or all not.

        Raises
        ------
        RecorderError
            If the writer thread failed or the recorder is closed.
        ValueError
            If ``row`` does not have :attr:`packed_width` values, or the chunk holds
            samples written by :meth:`write`.
        """
        if self._error is not None or self._closed:
            self._raise_state()
        i = self._i
        chunk = self._chunk
        flat = chunk.flat
        if not chunk.packed:
            if i:
                raise ValueError("this chunk holds samples written by write(): use write")
            if flat is None:
                flat = chunk.flat = np.empty((self.chunk_samples, self.packed_width))
            chunk.packed = True
        flat[i] = row
        i += 1
        if i == self.chunk_samples:
            self._submit(i, None)
        else:
            self._i = i

    def _submit(self, n: int, done: threading.Event | None) -> None:
        """Queue the current chunk with ``n`` samples and start a new one."""
        self._queue.put((_CHUNK, self._chunk, n, done))
        self._submitted += n
        try:
            chunk = self._pool.pop()
        except IndexError:
            chunk = _Chunk(self.channels, self.chunk_samples)
            self._extra += 1
        self._chunk = chunk
        self._rows = chunk.rows
        self._i = 0

    # -- boundaries ---------------------------------------------------------------

    def flush(self, wait: bool = False) -> None:
        """Queue the partly filled chunk now (e.g. at a trial boundary).

        Parameters
        ----------
        wait : bool
            Return only once everything recorded so far is in the sink (for
            :class:`HDF5StreamSink`: flushed to the OS).

        Raises
        ------
        RecorderError
            If the writer thread failed (also one found while waiting) or the
            recorder is closed.
        """
        if self._error is not None or self._closed:
            self._raise_state()
        done = threading.Event() if wait else None
        if self._i:
            self._submit(self._i, done)
        elif done is not None:
            self._queue.put((_SYNC, None, 0, done))
        if done is not None:
            done.wait()
            if self._error is not None:
                self._raise_state()

    def close(self, attrs: Mapping[str, Any] | None = None) -> None:
        """Write the remaining samples, let the sink store ``attrs``, stop the thread.

        Calling it again does nothing.

        Raises
        ------
        RecorderError
            If the writer thread failed at any time (the sink is still closed).
        """
        if self._closed:
            return
        self._closed = True
        if self._i and self._error is None:
            self._queue.put((_CHUNK, self._chunk, self._i, None))
            self._submitted += self._i
            self._i = 0
        self._queue.put((_CLOSE, dict(attrs or {}), 0, None))
        self._thread.join()
        if self._error is not None:
            raise RecorderError(f"the recorder's writer failed: {self._error!r}") from self._error

    def __enter__(self) -> SampleRecorder:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def _raise_state(self) -> None:
        if self._error is not None:
            raise RecorderError(f"the recorder's writer failed: {self._error!r}") from self._error
        raise RecorderError("the recorder is closed")

    # -- state --------------------------------------------------------------------

    @property
    def samples(self) -> int:
        """Samples recorded by :meth:`write`."""
        return self._submitted + self._i

    @property
    def samples_written(self) -> int:
        """Samples the sink has accepted so far."""
        return self._samples_written

    @property
    def extra_chunks_allocated(self) -> int:
        """Chunks allocated in :meth:`write`/:meth:`flush` because the pool was empty."""
        return self._extra

    @property
    def closed(self) -> bool:
        return self._closed

    # -- writer thread ------------------------------------------------------------

    def _writer(self, opened: threading.Event) -> None:
        normal_scheduling_for_this_thread()
        sink = self.sink
        try:
            sink.open(self.channels)
        except BaseException as exc:  # reported by __init__
            self._error = exc
            opened.set()
            return
        opened.set()
        get = self._queue.get
        closed = False
        while not closed:
            kind, payload, n, done = get()
            try:
                if kind == _CHUNK:
                    if self._error is None:
                        if payload.packed:
                            payload.unpack(self.channels, n)
                        sink.write_chunk(payload.by_name, n)
                        self._samples_written += n
                    payload.packed = False
                    self._pool.append(payload)
                elif kind == _CLOSE:
                    closed = True
                    sink.close(payload)
            except BaseException as exc:
                if self._error is None:
                    self._error = exc
                if kind == _CHUNK:
                    payload.packed = False
                    self._pool.append(payload)
            finally:
                if done is not None:
                    done.set()
