"""Parameters of the simulated arm and of the simulated apparatus (SI units)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hapticlab.design import D_ADM, M_ADM
from hapticlab.model.rigid_body import base_parameters


@dataclass(frozen=True)
class ArmParameters:
    """Segment parameters of the two-link arm.

    Defaults are the inertia of the authors' simulation as reconstructed in
    the engineering notes (they reproduce pi_sim = [0.1945, 0.0737, 0.0838]
    kg m^2 to four digits); ``l2 = 0.34 m`` is the common forearm length and
    does not enter pi.

    Attributes
    ----------
    m1, m2 : float
        Segment masses in kg.
    l1, l2 : float
        Upper-arm and forearm (to the hand) lengths in m.
    lc1, lc2 : float
        Joint-to-centre-of-mass distances in m.
    I1, I2 : float
        Moments of inertia about the centres of mass in kg m^2.
    """

    m1: float = 1.93
    m2: float = 1.52
    l1: float = 0.29
    l2: float = 0.34
    lc1: float = 0.165
    lc2: float = 0.19
    I1: float = 0.0141
    I2: float = 0.0188

    @property
    def pi(self) -> np.ndarray:
        """Base inertial parameters, eq 12, kg m^2."""
        return base_parameters(self.m1, self.m2, self.l1, self.lc1, self.lc2, self.I1, self.I2)


@dataclass(frozen=True)
class ApparatusParameters:
    """Simulated manipulandum.

    Attributes
    ----------
    M_adm, D_adm : (2, 2) arrays
        Admittance inertia (kg) and damping (N s/m), paper section 2.3.2.
    M_handle : (2, 2) array
        Handle inertia above the force sensor, kg.
    shoulder : (2,) array
        Shoulder position in the apparatus frame, m. The default puts the
        central posture [0, 0.45] m at the centre of the +/-0.20 m workspace.
    encoder_resolution : float
        Position quantisation in m (1 um encoders); 0 disables it.
    force_noise : float
        Standard deviation of white force-sensor noise per axis in N.
    """

    M_adm: np.ndarray = field(default_factory=lambda: M_ADM.copy())
    D_adm: np.ndarray = field(default_factory=lambda: D_ADM.copy())
    M_handle: np.ndarray = field(default_factory=lambda: np.diag([0.25, 0.25]))
    shoulder: np.ndarray = field(default_factory=lambda: np.array([0.0, -0.45]))
    encoder_resolution: float = 1e-6
    force_noise: float = 0.05
