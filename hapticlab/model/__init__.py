"""The shared physics: kinematics, rigid-body dynamics, the apparatus coupling, the drive.

One implementation each, used by the analysis, the simulations, the simulated
world and its compiled kernel (:mod:`hapticlab.model.kernel`). Imports only
NumPy, numba and :mod:`hapticlab.design`. The names below are exported lazily, so importing the
package loads numba only when a function is used.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "forward_kinematics": "kinematics",
    "inverse_kinematics": "kinematics",
    "elbow_position": "kinematics",
    "jacobian": "kinematics",
    "jacobian_dot": "kinematics",
    "joint_kinematics": "kinematics",
    "external_torque": "kinematics",
    "endpoint_impedance": "kinematics",
    "base_parameters": "rigid_body",
    "base_regressor": "rigid_body",
    "inertia_matrix": "rigid_body",
    "coriolis_matrix": "rigid_body",
    "inverse_dynamics": "rigid_body",
    "coupled_acceleration": "coupling",
    "admittance_coupled_acceleration": "coupling",
    "impedance_torque": "impedance",
    "quintic_segment": "setpoint",
    "reference_state": "setpoint",
    "hold_segment": "setpoint",
    "servo_force": "setpoint",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    """The exported names, imported from their module on first use (PEP 562)."""
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
