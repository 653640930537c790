"""A single-producer single-consumer ring of fixed-size records in shared memory.

The control cycle's process and the main process exchange samples and commands
through two :class:`ShmRing` objects (``docs/control-loop.md``, "The loop
process"). A ring is one :class:`multiprocessing.shared_memory.SharedMemory`
block: a header with two monotonically increasing 64-bit counters and a
preallocated array of ``capacity`` records of one NumPy structured dtype. No
push or pop allocates an array, takes a lock or makes a system call.

Memory ordering
---------------
Each counter has exactly one writer: the producer writes ``written`` (records
published), the consumer writes ``read`` (records consumed); each side only
reads the other's. The counters sit on separate 64-byte cache lines and are
naturally aligned 8-byte words, so a load or store of one is a single machine
access (never torn) on x86-64 and AArch64. The producer fills slot
``written % capacity`` *before* it stores ``written + 1``; the consumer loads
``written`` *before* it reads the slot, and copies the slot out *before* it
stores ``read + 1``, which is what lets the producer reuse the slot. On x86-64
(total store order: stores are seen in program order, loads are not reordered
with older loads) this is sufficient without explicit fences: a consumer that
sees the new counter sees the slot's bytes. On a weakly ordered CPU (ARM) the
same argument needs a release store and an acquire load, which CPython offers
no portable way to issue; there the interpreter's own synchronisation between
the two accesses is what the ring relies on (documented, not proven). The
counters never wrap in practice (2^64 records at 1 MHz is 580 000 years);
``written - read`` is the fill level, at most ``capacity``. A full ring is
reported to the producer (:meth:`ShmRing.reserve` returns None,
:meth:`ShmRing.push` returns False) and never overwritten.
"""

from __future__ import annotations

from multiprocessing import shared_memory

import numpy as np

_LINE = 64
"""Bytes of a cache line: each counter has a line of its own."""
_HEADER = 3 * _LINE
"""Counters (written, read) on the first two lines; capacity and record size on the third."""
_WRITTEN, _READ = 0, _LINE // 8
_CAPACITY, _ITEMSIZE = 2 * _LINE // 8, 2 * _LINE // 8 + 1


class RingFull(RuntimeError):
    """A record could not be pushed: the consumer has not taken the ring's records."""


class ShmRing:
    """One direction of a single-producer single-consumer exchange of records.

    Create it with :meth:`create` in one process and :meth:`attach` to it by
    :attr:`name` in the other; one process only pushes, the other only pops.

    Parameters
    ----------
    shm : SharedMemory
        The block (header and records).
    dtype : numpy.dtype
        The records' structured dtype (the same in both processes).
    owner : bool
        True in the process that created the block (it unlinks it in :meth:`close`).
    """

    def __init__(self, shm: shared_memory.SharedMemory, dtype: np.dtype, owner: bool) -> None:
        self.shm = shm
        self.dtype = np.dtype(dtype)
        self.owner = owner
        buf = shm.buf
        self._header = np.ndarray((_HEADER // 8,), dtype=np.uint64, buffer=buf)
        capacity = int(self._header[_CAPACITY])
        if int(self._header[_ITEMSIZE]) != self.dtype.itemsize:
            raise ValueError(
                f"ring {shm.name}: records of {int(self._header[_ITEMSIZE])} bytes, "
                f"this dtype has {self.dtype.itemsize}"
            )
        self.capacity = capacity
        self._mask = capacity - 1
        self.records = np.ndarray((capacity,), dtype=self.dtype, buffer=buf, offset=_HEADER)
        """The slots (a view of the shared block)."""
        # each side keeps its own counter in a Python int (it is the only writer of it)
        self._w = int(self._header[_WRITTEN])
        self._r = int(self._header[_READ])

    # ------------------------------------------------------------------ creation
    @classmethod
    def create(cls, dtype: np.dtype, capacity: int, name: str | None = None) -> ShmRing:
        """A new ring of ``capacity`` records (a power of two) of ``dtype``."""
        capacity = int(capacity)
        if capacity < 2 or capacity & (capacity - 1):
            raise ValueError(f"capacity must be a power of two >= 2, got {capacity}")
        dtype = np.dtype(dtype)
        size = _HEADER + capacity * dtype.itemsize
        shm = shared_memory.SharedMemory(name=name, create=True, size=size)
        header = np.ndarray((_HEADER // 8,), dtype=np.uint64, buffer=shm.buf)
        header[:] = 0
        header[_CAPACITY] = capacity
        header[_ITEMSIZE] = dtype.itemsize
        del header
        # touch every page now, so that no push faults a page in later
        np.ndarray((size,), dtype=np.uint8, buffer=shm.buf)[:] = 0
        np.ndarray((_HEADER // 8,), dtype=np.uint64, buffer=shm.buf)[_CAPACITY] = capacity
        np.ndarray((_HEADER // 8,), dtype=np.uint64, buffer=shm.buf)[_ITEMSIZE] = dtype.itemsize
        return cls(shm, dtype, owner=True)

    @classmethod
    def attach(cls, name: str, dtype: np.dtype) -> ShmRing:
        """The ring ``name`` created by another process."""
        shm = shared_memory.SharedMemory(name=name)
        return cls(shm, dtype, owner=False)

    @property
    def name(self) -> str:
        """The shared-memory block's name (to :meth:`attach` in the other process)."""
        return self.shm.name

    # ------------------------------------------------------------------ state
    @property
    def written(self) -> int:
        """Records published so far (the producer's counter, read from the block)."""
        return int(self._header[_WRITTEN])

    @property
    def read(self) -> int:
        """Records consumed so far (the consumer's counter, read from the block)."""
        return int(self._header[_READ])

    def __len__(self) -> int:
        """Records published and not consumed yet."""
        return self.written - self.read

    # ------------------------------------------------------------------ producer
    def reserve(self) -> np.void | None:
        """The next free slot, to fill in place before :meth:`publish`; None when full.

        The slot is a view into the shared block (no copy); reserving twice
        without publishing returns the same slot.
        """
        w = self._w
        if w - int(self._header[_READ]) >= self.capacity:
            return None
        return self.records[w & self._mask]

    def publish(self) -> None:
        """Make the slot filled after :meth:`reserve` visible to the consumer."""
        self._w = w = self._w + 1
        self._header[_WRITTEN] = w  # after the slot's bytes: see the module's ordering note

    def push(self, record: np.void | np.ndarray | tuple) -> bool:
        """Copy ``record`` into the ring; False (nothing written) when the ring is full."""
        slot = self.reserve()
        if slot is None:
            return False
        self.records[self._w & self._mask] = record
        self.publish()
        return True

    # ------------------------------------------------------------------ consumer
    def pop_into(self, out: np.ndarray) -> bool:
        """Copy the oldest record into ``out`` (a 0-d or 1-element array of the dtype).

        Returns False, leaving ``out`` as it was, when the ring is empty.
        """
        r = self._r
        if r == int(self._header[_WRITTEN]):
            return False
        out[...] = self.records[r & self._mask]
        self._r = r = r + 1
        self._header[_READ] = r  # after the copy: the producer may reuse the slot now
        return True

    def peek(self) -> np.void | None:
        """A view of the oldest record, or None when empty; :meth:`release` consumes it.

        The view is valid until :meth:`release` (the producer does not reuse the
        slot before): the consumer may read it in place without a copy.
        """
        r = self._r
        if r == int(self._header[_WRITTEN]):
            return None
        return self.records[r & self._mask]

    def release(self) -> None:
        """Consume the record :meth:`peek` returned."""
        self._r = r = self._r + 1
        self._header[_READ] = r

    # ------------------------------------------------------------------ end
    def close(self) -> None:
        """Detach; the creating process also removes the block. Idempotent."""
        if self.shm is None:
            return
        self.records = None  # type: ignore[assignment]
        self._header = None  # type: ignore[assignment]
        shm, self.shm = self.shm, None
        try:
            shm.close()
        except BufferError:
            pass  # a view is still alive somewhere; the block goes with the process
        if self.owner:
            try:
                shm.unlink()
            except FileNotFoundError:
                pass
