"""Storage steps of the recorded quantities (hapticlab.session.quantise, D65)."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from hapticlab.apparatus.manipulandum import RECORD_CHANNELS
from hapticlab.session import Channel, HDF5StreamSink, SampleRecorder
from hapticlab.session.model import COMPRESSION
from hapticlab.session.quantise import (
    FORCE_STEP,
    POSITION_STEP,
    STEP_ATTR,
    TORQUE_STEP,
    check_step,
    quantise,
)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_values_become_multiples_within_half_a_step(dtype):
    rng = np.random.default_rng(0)
    x = rng.normal(0.0, 0.7, (5000, 2)).astype(dtype)
    q = quantise(x, FORCE_STEP)
    assert q.dtype == x.dtype and q.shape == x.shape
    assert np.max(np.abs(q.astype(float) - x.astype(float))) <= FORCE_STEP / 2
    k = q.astype(float) / FORCE_STEP
    np.testing.assert_array_equal(k, np.round(k))
    np.testing.assert_array_equal(quantise(q, FORCE_STEP), q)  # idempotent


def test_one_step_per_column_and_non_finite_values_kept():
    x = np.array([[0.1234567, 0.1234567], [np.nan, np.inf]])
    q = quantise(x, (2.0**-4, 2.0**-20))
    assert q[0, 0] == 0.125 and abs(q[0, 1] - 0.1234567) <= 2.0**-21
    assert np.isnan(q[1, 0]) and q[1, 1] == np.inf


def test_in_place():
    x = np.linspace(0, 1, 11)
    out = quantise(x, 2.0**-2, out=x)
    assert out is x
    np.testing.assert_array_equal(x, np.round(np.linspace(0, 1, 11) * 4) / 4)


@pytest.mark.parametrize("bad", [0.0, -0.25, 0.001, 3.0, float("nan"), float("inf")])
def test_a_step_must_be_a_positive_power_of_two(bad):
    with pytest.raises(ValueError, match="power of two"):
        check_step(bad)


def test_channel_checks_its_step():
    with pytest.raises(ValueError, match="float dtype"):
        Channel("n", (), np.int64, step=2.0**-3)
    with pytest.raises(ValueError, match="3 steps"):
        Channel("f", (2,), np.float32, step=(2.0**-3,) * 3)
    assert Channel("f", (2,), step=(0.5, 0.5)).step == (0.5, 0.5)
    assert Channel("f", (2,), step=[0.25]).step == 0.25


def test_the_manipulandum_records_the_wrench_at_force_and_torque_steps():
    wrench = next(c for c in RECORD_CHANNELS if c.name == "wrench")
    assert wrench.step == (FORCE_STEP,) * 3 + (TORQUE_STEP,) * 3


class _Sink(HDF5StreamSink):
    FLETCHER32 = True
    COMPRESSION = COMPRESSION


def _record(path, channels, values):
    with SampleRecorder(_Sink(path, "raw"), channels, chunk_samples=1000) as rec:
        for row in values:
            rec.write([row])
    with h5py.File(path, "r") as f:
        ds = f["raw/f"]
        return ds[()], ds.attrs.get(STEP_ATTR), ds.id.get_storage_size()


def test_the_stream_sink_stores_rounded_values_and_the_step_and_they_compress(tmp_path):
    rng = np.random.default_rng(1)
    noise = rng.normal(0.0, 0.65, (4000, 2)).astype(np.float32)  # a sensor's force noise
    stepped = Channel("f", (2,), np.float32, step=FORCE_STEP)
    plain = Channel("f", (2,), np.float32)
    got, step, size_q = _record(tmp_path / "q.h5", [stepped], noise)
    np.testing.assert_array_equal(got, quantise(noise, FORCE_STEP))
    assert step == FORCE_STEP
    got, step, size_plain = _record(tmp_path / "p.h5", [plain], noise)
    np.testing.assert_array_equal(got, noise)
    assert step is None
    # float32 noise: 24 random mantissa bits; at the step about 14 bits are left
    assert size_q < 0.75 * size_plain


def test_encoder_counts_stay_recoverable_at_the_position_step():
    counts = np.arange(-600_000, 600_001, 997)
    x = counts * 1e-6
    q = quantise(x, POSITION_STEP)
    np.testing.assert_array_equal(np.round(q / 1e-6), counts)
