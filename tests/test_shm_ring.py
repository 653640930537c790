"""The shared-memory ring of the loop process (hapticlab.control.shm_ring): 10^6 records
across two processes, none lost, none reordered; a full ring reported, never overwritten."""

from __future__ import annotations

import multiprocessing as mp

import numpy as np
import pytest

from hapticlab.control.shm_ring import ShmRing

RECORD = np.dtype([("seq", np.int64), ("value", np.float64, (3,))])
N = 1_000_000


def _produce(name: str, n: int, full_out) -> None:
    """Child: push records 0..n-1 in order; count the pushes refused because the ring was full."""
    ring = ShmRing.attach(name, RECORD)
    full = 0
    rec = np.zeros((), dtype=RECORD)
    for i in range(n):
        rec["seq"] = i
        rec["value"] = (i, 2.0 * i, -i)
        while not ring.push(rec):
            full += 1  # the consumer is behind: try again, never overwrite
    full_out.value = full
    ring.close()


def test_a_million_records_cross_processes_in_order_and_none_lost():
    ring = ShmRing.create(RECORD, 1024)
    ctx = mp.get_context("spawn")
    full = ctx.Value("q", -1)
    child = ctx.Process(target=_produce, args=(ring.name, N, full))
    child.start()
    try:
        out = np.zeros((), dtype=RECORD)
        seen = np.empty(N, dtype=np.int64)
        bad_values = 0
        i = 0
        while i < N:
            if ring.pop_into(out):
                s = int(out["seq"])
                seen[i] = s
                v = out["value"]
                bad_values += v[0] != s or v[1] != 2.0 * s or v[2] != -s
                i += 1
            elif not child.is_alive() and len(ring) == 0:
                break
        child.join(60)
        assert child.exitcode == 0
        assert i == N, f"{N - i} records lost"
        np.testing.assert_array_equal(seen, np.arange(N))  # none reordered, none repeated
        assert bad_values == 0  # no torn record
        assert ring.written == ring.read == N
        assert full.value >= 0
    finally:
        if child.is_alive():
            child.kill()
        ring.close()


def test_a_full_ring_is_reported_and_never_overwritten():
    ring = ShmRing.create(RECORD, 8)
    try:
        for i in range(8):
            assert ring.push((i, (i, i, i)))
        assert len(ring) == 8
        assert ring.reserve() is None
        assert not ring.push((99, (0, 0, 0)))  # refused
        assert ring.written == 8
        out = np.zeros((), dtype=RECORD)
        got = []
        while ring.pop_into(out):
            got.append(int(out["seq"]))
        assert got == list(range(8))  # the refused record overwrote nothing
        assert not ring.pop_into(out)
        assert ring.push((8, (8, 8, 8)))  # space again after the pops
        view = ring.peek()
        assert int(view["seq"]) == 8
        ring.release()
        assert len(ring) == 0
    finally:
        ring.close()


def test_attach_checks_the_record_size_and_capacity_is_a_power_of_two():
    with pytest.raises(ValueError, match="power of two"):
        ShmRing.create(RECORD, 6)
    ring = ShmRing.create(RECORD, 4)
    try:
        with pytest.raises(ValueError, match="bytes"):
            ShmRing.attach(ring.name, np.dtype([("seq", np.int64)]))
    finally:
        ring.close()
