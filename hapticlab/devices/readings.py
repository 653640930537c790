"""What the devices report, in SI units (conversion happens inside backends)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class StageFeedback(NamedTuple):
    """One reading of a servo stage.

    Attributes
    ----------
    position : float
        Carriage position along the axis, m (apparatus frame).
    velocity : float
        Carriage velocity, m/s.
    enabled : bool
        Power stage on (CiA 402: OPERATION ENABLED).
    fault : str or None
        The drive's fault, None when healthy.
    timestamp : float
        Clock time of the measurement, s.
    """

    position: float
    velocity: float
    enabled: bool
    fault: str | None
    timestamp: float


class WrenchSample(NamedTuple):
    """One sample of a 6-axis force/torque sensor (sensor frame, bias removed).

    Attributes
    ----------
    wrench : (6,) array
        ``[fx, fy, fz, mx, my, mz]`` in N and N m: the force and moment the
        handle exerts on the sensor.
    counter : int
        Sample counter of the sensor; it increments with every new sample,
        so an unchanged counter means a repeated (stale) sample.
    saturated : bool
        True when any channel reached its full scale.
    timestamp : float
        Clock time of the measurement, s.
    """

    wrench: np.ndarray
    counter: int
    saturated: bool
    timestamp: float


class RigidBodyPose(NamedTuple):
    """Pose of a tracked rigid body: position (3,) in m and rotation matrix (3, 3)."""

    position: np.ndarray
    rotation: np.ndarray


class MocapFrame(NamedTuple):
    """One frame of motion capture (apparatus frame, m).

    Attributes
    ----------
    frame : int
        Frame number of the camera system.
    timestamp : float
        Clock time of the frame, s.
    markers : dict of str to (3,) array
        Marker positions by label; a missing marker is NaN.
    missing : frozenset of str
        Labels of markers not seen in this frame.
    bodies : dict of str to RigidBodyPose
        Tracked rigid bodies by name.
    """

    frame: int
    timestamp: float
    markers: dict[str, np.ndarray]
    missing: frozenset[str]
    bodies: dict[str, RigidBodyPose]
