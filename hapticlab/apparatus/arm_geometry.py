"""Arm lengths and shoulder position from motion capture, with a typed fallback.

The shoulder, elbow and hand markers give the upper-arm length
``l1 = |elbow - shoulder|`` and the forearm length to the handle
``l2 = |hand - elbow|`` (the 2-link model of eq 21-23 in the horizontal
plane, so only the x/y components count) and the shoulder position in the
apparatus frame. Frames in which any of the three is missing are skipped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hapticlab.clock import Clock
from hapticlab.devices import MotionCapture

ROLES = ("shoulder", "elbow", "hand")


class ArmMeasurementError(RuntimeError):
    """Motion capture could not measure the arm (too few complete frames)."""


@dataclass(frozen=True)
class ArmMeasurement:
    """Arm geometry in m (apparatus frame) with its spread over frames.

    Attributes
    ----------
    l1, l2 : float
        Upper-arm and forearm lengths, m.
    shoulder : (2,) array
        Shoulder position, m.
    l1_sd, l2_sd : float
        Standard deviation over frames, m (0 when typed).
    n_frames : int
        Complete frames used (0 when typed).
    source : str
        ``"motion capture"`` or ``"typed"``.
    """

    l1: float
    l2: float
    shoulder: np.ndarray
    l1_sd: float = 0.0
    l2_sd: float = 0.0
    n_frames: int = 0
    source: str = "typed"

    @classmethod
    def typed(cls, l1: float, l2: float, shoulder) -> ArmMeasurement:
        """Geometry entered by the operator (lengths > 0 m)."""
        if not (0.05 < l1 < 1.0 and 0.05 < l2 < 1.0):
            raise ValueError(f"arm lengths l1={l1} m, l2={l2} m are not plausible (0.05-1 m)")
        return cls(float(l1), float(l2), np.asarray(shoulder, dtype=float).reshape(2))


def measure_arm(
    mocap: MotionCapture,
    clock: Clock,
    duration_s: float = 1.0,
    labels: dict[str, str] | None = None,
    min_frames: int = 10,
) -> ArmMeasurement:
    """Average the arm geometry over ``duration_s`` of motion-capture frames.

    Parameters
    ----------
    mocap : MotionCapture
        INACTIVE or ACTIVE.
    clock : Clock
        Polled at the motion-capture frame rate (each new frame counts once).
    duration_s : float
    labels : dict, optional
        Marker label per role (``shoulder``, ``elbow``, ``hand``); default the
        role names.
    min_frames : int
        Fewer complete frames raise :class:`ArmMeasurementError`.
    """
    labels = labels or {r: r for r in ROLES}
    missing_roles = [r for r in ROLES if r not in labels]
    if missing_roles:
        raise ValueError(f"no marker label for {', '.join(missing_roles)}")
    end = clock.now() + duration_s
    seen: set[int] = set()
    rows = []
    poll = 1e-3
    while clock.now() < end:
        frame = mocap.read()
        if frame.frame not in seen:
            seen.add(frame.frame)
            pts = [frame.markers.get(labels[r]) for r in ROLES]
            if all(p is not None and np.all(np.isfinite(p[:2])) for p in pts):
                rows.append(np.stack([p[:2] for p in pts]))
        clock.sleep(poll)
    if len(rows) < min_frames:
        raise ArmMeasurementError(
            f"only {len(rows)} of {len(seen)} motion-capture frames showed shoulder, elbow "
            f"and hand markers (need {min_frames}); check the markers or type the lengths"
        )
    p = np.stack(rows)  # (n, 3, 2)
    l1 = np.hypot(*(p[:, 1] - p[:, 0]).T)
    l2 = np.hypot(*(p[:, 2] - p[:, 1]).T)
    return ArmMeasurement(
        l1=float(l1.mean()),
        l2=float(l2.mean()),
        shoulder=p[:, 0].mean(axis=0),
        l1_sd=float(l1.std(ddof=1)),
        l2_sd=float(l2.std(ddof=1)),
        n_frames=len(rows),
        source="motion capture",
    )
