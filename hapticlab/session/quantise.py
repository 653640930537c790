"""Storage resolution of the recorded quantities: rounding to a power-of-two step.

A noisy float's low mantissa bits are random and no lossless compressor removes
them: the session's 4 kHz sensor wrench, stored as float32, compresses to 89 % of its
size. Rounded to a multiple of a power of two, ``step = 2**-k``, a value's low mantissa
bits are zero and the byte shuffle and zstd of :data:`~hapticlab.session.model.COMPRESSION`
remove them. This is the quantisation of numcodecs' ``Quantize`` and netCDF-4's
``nc_def_var_quantize``, applied to an absolute step in the quantity's SI unit
instead of a number of digits: a stored value is within ``step / 2`` of the measured
one, everywhere, and the values stay floats, so every HDF5 reader reads them as before.

The steps (:data:`TRIAL_STEPS` and the channels' ``step``) lie below the resolution of
the devices that measure the quantity (an F/T sensor's count, an encoder's increment,
the drive's velocity unit): ``docs/data-format.md`` tables them with those resolutions
(decision D65). Each quantised dataset carries its step in the attribute
:data:`STEP_ATTR`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

STEP_ATTR = "quantisation_step"
"""Dataset attribute: the step the stored values are multiples of, per column (SI units)."""

FORCE_STEP = 2.0**-12
"""Forces: 0.24 mN (a 16-bit F/T sensor's count is 3 mN or more: full scale / 16384)."""
TORQUE_STEP = 2.0**-16
"""Torques: 15 µN m."""
POSITION_STEP = 2.0**-30
"""Positions: 0.93 nm (the encoders' 1 µm count stays recoverable, ``round(x / 1e-6)``)."""
VELOCITY_STEP = 2.0**-26
"""Velocities: 15 nm/s (the simulated stage's 0.1 µm/s resolution stays recoverable)."""
MARKER_STEP = 2.0**-20
"""Marker positions: 0.95 µm (a motion-capture marker's residual is 0.1-0.5 mm)."""
DURATION_STEP = 2.0**-26
"""Compute durations of the loop: 15 ns."""

TRIAL_STEPS: dict[str, float] = {"x": POSITION_STEP, "f_sensor": FORCE_STEP}
"""Step of each trial sample dataset that is quantised (``u_pert``, a smooth profile that
compresses without it, is stored as computed)."""


def check_step(step: float | Sequence[float]) -> tuple[float, ...]:
    """The step(s) as a tuple of floats, each a positive power of two.

    Raises
    ------
    ValueError
        If a step is not a finite positive power of two (rounding to any other
        step leaves random low bits and saves nothing).
    """
    steps = (float(step),) if np.isscalar(step) else tuple(float(s) for s in step)
    for s in steps:
        if not (math.isfinite(s) and s > 0.0 and math.frexp(s)[0] == 0.5):
            raise ValueError(f"quantisation step must be a positive power of two, got {s!r}")
    return steps


def quantise(
    values: np.ndarray, step: float | Sequence[float], out: np.ndarray | None = None
) -> np.ndarray:
    """``values`` rounded to the nearest multiple of ``step``.

    Parameters
    ----------
    values : array
        Samples along the first axis; float32 or float64.
    step : float or sequence of float
        One power-of-two step, or one per element of the last axis.
    out : array, optional
        Where to put the result (same shape and dtype as ``values``; may be ``values``
        itself); a new array by default.

    Returns
    -------
    array
        ``rint(values / step) * step``: exact in binary floating point (the step is a
        power of two), within ``step / 2`` of ``values``; non-finite values unchanged.
    """
    steps = np.asarray(check_step(step), dtype=values.dtype)
    out = np.multiply(values, 1.0 / steps, out=out)
    np.rint(out, out=out)
    out *= steps
    return out
