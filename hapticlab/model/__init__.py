"""The shared physics: kinematics, rigid-body dynamics, the apparatus coupling, the drive.

One implementation each, used by the analysis, the simulations, the simulated
world and its compiled kernel (:mod:`hapticlab.model.kernel`). Imports only
NumPy, numba and :mod:`hapticlab.design`. The names below are exported lazily, so importing the
package loads numba only when a function is used.
"""

from __future__ import annotations

from hapticlab.registry import lazy_exports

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
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
