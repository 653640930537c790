"""Simulated participants (the linear and the neuromechanical arm) and simulated sessions.

See ``docs/simulation.md`` and ``docs/neuromechanical.md``.
"""

from hapticlab.sim.arm import ApparatusParameters, ArmParameters
from hapticlab.sim.linear_arm import LinearArm, LinearArmParameters, minimum_jerk
from hapticlab.sim.neuromechanical import NeuromechanicalArm, NeuromechanicalParameters
from hapticlab.sim.noise import brownian_noise
from hapticlab.sim.session import SimulationConfig, simulate_session

__all__ = [
    "ApparatusParameters",
    "ArmParameters",
    "LinearArm",
    "LinearArmParameters",
    "NeuromechanicalArm",
    "NeuromechanicalParameters",
    "SimulationConfig",
    "brownian_noise",
    "minimum_jerk",
    "simulate_session",
]
