"""Constrained number types shared by every configuration model (rig and protocol files).

A value written in a configuration file for a number must be a number: a
boolean (``yes``, ``true``) or a string is refused instead of being read as 1
or parsed, an integer field refuses a float (``1e6``), and every number is
finite. Each field adds its physical range (``docs/rig-files.md``,
``docs/protocols.md``), so that a value that is a number but not a plausible
one (``M_adm: 1e300``) is refused when the file is loaded, before any device
is built.

:func:`real` and :func:`integer` build the annotated types; the aliases below
are the ranges used by more than one model.
"""

from __future__ import annotations

import numbers
from typing import Annotated, Any, Literal

from pydantic import BeforeValidator, Field


def _describe(value: Any) -> str:
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, str):
        return "a string"
    if value is None:
        return "null"
    return f"a {type(value).__name__}"


def _real(value: Any) -> Any:
    """A real number (int or float, not bool); anything else is refused."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"must be a number, not {_describe(value)}")
    return value


def _integer(value: Any) -> Any:
    """An integer (not bool, not float); anything else is refused."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"must be an integer, not {_describe(value)}")
    return int(value)


def real(
    *,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
) -> Any:
    """A finite float field in the given range, refusing booleans and strings.

    Parameters
    ----------
    ge, gt, le, lt : float, optional
        Bounds as in :func:`pydantic.Field`.

    Returns
    -------
    typing.Annotated
        ``float`` with the validators, for use as a field annotation.
    """
    return Annotated[
        float, BeforeValidator(_real), Field(ge=ge, gt=gt, le=le, lt=lt, allow_inf_nan=False)
    ]


def integer(
    *,
    ge: int | None = None,
    gt: int | None = None,
    le: int | None = None,
    lt: int | None = None,
) -> Any:
    """An integer field in the given range, refusing booleans, floats and strings.

    Parameters
    ----------
    ge, gt, le, lt : int, optional
        Bounds as in :func:`pydantic.Field`.

    Returns
    -------
    typing.Annotated
        ``int`` with the validators, for use as a field annotation.
    """
    return Annotated[int, BeforeValidator(_integer), Field(ge=ge, gt=gt, le=le, lt=lt)]


def int_choice(*values: int) -> Any:
    """An integer field that must be one of ``values`` (``Literal``, refusing booleans)."""
    return Annotated[Literal[values], BeforeValidator(_integer)]


# ---------------------------------------------------------------------------- shared ranges
Coordinate = real(ge=-5.0, le=5.0)
"""A position coordinate of the apparatus or the protocol, m (a lab is a few metres)."""

Position = tuple[Coordinate, Coordinate]
"""A point ``(x1, x2)`` in the plane, m."""

Duration = real(ge=0.0, le=600.0)
"""A time span of the session (waits, holds, recordings), s: at most 10 min."""

Timeout = real(gt=0.0, le=600.0)
"""A timeout or watchdog delay, s: positive, at most 10 min."""

Latency = real(ge=0.0, le=0.25)
"""An emulated or simulated latency, s."""

RateHz = real(ge=1.0, le=100_000.0)
"""A sample or loop rate, Hz: 1 Hz to 100 kHz."""

AngleDeg = real(ge=-360.0, le=360.0)
"""An angle in degrees."""

NodeId = integer(ge=1, le=127)
"""A CANopen node id."""

Seed = integer(ge=0, le=2**63 - 1)
"""A random seed (stored as int64 in session files)."""

NonNegativeCount = integer(ge=0, le=1_000_000)
"""A count of events (missed polls, counter gaps, cameras)."""

__all__ = [
    "AngleDeg",
    "Coordinate",
    "Duration",
    "Latency",
    "NodeId",
    "NonNegativeCount",
    "Position",
    "RateHz",
    "Seed",
    "Timeout",
    "int_choice",
    "integer",
    "real",
]
