"""A trial's capture (hapticlab.apparatus.capture), shared by the manipulandum and the
loop process's proxy."""

import numpy as np
import pytest

from hapticlab.apparatus.capture import TrialCapture


def test_samples_are_copied_until_the_buffers_are_full():
    cap = TrialCapture()
    cap.append(0.0, np.ones(2), np.ones(2), np.ones(2))  # no capture: nothing copied
    assert cap.count == 0 and not cap.full
    cap.begin(2)
    x = np.array([0.1, 0.2])
    for i in range(3):
        cap.append(i * 1e-3, x, x + i, -x)
        x[:] += 1.0  # the caller's views change: the capture keeps copies
    assert cap.count == 2 and cap.full
    out = cap.end()
    np.testing.assert_array_equal(out["t"], [0.0, 1e-3])
    np.testing.assert_array_equal(out["x"], [[0.1, 0.2], [1.1, 1.2]])
    np.testing.assert_array_equal(out["f_sensor"], [[0.1, 0.2], [2.1, 2.2]])
    np.testing.assert_array_equal(out["u_pert"], [[-0.1, -0.2], [-1.1, -1.2]])
    assert not cap.full
    with pytest.raises(RuntimeError, match="no capture in progress"):
        cap.end()
