"""Simulated devices: the world (apparatus physics and a simulated participant) and the
stage, force-sensor and motion-capture backends that read it. See
``docs/simulated-devices.md``.
"""

from hapticlab.devices.simulated.backends import (
    SimulatedForceSensorBackend,
    SimulatedMotionCaptureBackend,
    SimulatedStageBackend,
)
from hapticlab.devices.simulated.participant import ArmParticipant, NoiseStream
from hapticlab.devices.simulated.world import PhysicsSample, SimulatedWorld, SimulationSection

__all__ = [
    "ArmParticipant",
    "NoiseStream",
    "PhysicsSample",
    "SimulatedForceSensorBackend",
    "SimulatedMotionCaptureBackend",
    "SimulatedStageBackend",
    "SimulatedWorld",
    "SimulationSection",
]
