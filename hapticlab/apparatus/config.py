"""Rig-file sections of the apparatus and of its safety supervisor (SI units).

These pydantic models are the ``apparatus:`` and ``safety:`` sections of a rig
file (``docs/rig-files.md``). Unknown fields are errors.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, model_validator

from hapticlab.config.types import Coordinate, Position, real
from hapticlab.design import D_ADM, M_ADM

AdmittanceMass = real(ge=0.1, le=100.0)
"""Admittance inertia per axis, kg."""
AdmittanceDamping = real(ge=0.0, le=1000.0)
"""Admittance damping per axis, N s/m."""
HandleMass = real(ge=0.0, le=20.0)
"""Handle inertia above the sensor per axis, kg."""
BandCutoff = real(ge=1.0, le=2000.0)
"""A cut-off of the admittance's band-split lead, Hz."""
Limits = tuple[Coordinate, Coordinate]
"""``(min, max)`` along one axis, m."""


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class ApparatusSection(_Section):
    """The 2-DoF manipulandum: which devices form it and its admittance (eq 25-26).

    Attributes
    ----------
    stages : (str, str)
        Device names of the x1 and x2 stages.
    force_sensor : str
        Device name of the force/torque sensor under the handle.
    motion_capture : str or None
        Device name of the motion-capture system (None: arm geometry typed in).
    M_adm, D_adm : (float, float)
        Diagonal admittance inertia (kg) and damping (N s/m), eq 26.
    M_handle : (float, float)
        Diagonal handle inertia above the sensor, kg (eq 25).
    workspace : ((float, float), (float, float))
        Allowed handle box per axis, m, apparatus frame.
    shoulder_fallback : (float, float)
        Shoulder position in the apparatus frame (m) used when it cannot be
        measured.
    lead_bands_hz : (float, float) or None
        Cut-offs (Hz, the first above the second) of the band-split lead
        (:class:`~hapticlab.apparatus.admittance.BandSplitLead`), which keeps the
        admittance loop stable with a delayed force sample and a drive's setpoint
        delay; None: the plain lead (``docs/control-loop.md``, "Delays").
    """

    stages: tuple[str, str] = ("stage_x1", "stage_x2")
    force_sensor: str = "force"
    motion_capture: str | None = "mocap"
    M_adm: tuple[AdmittanceMass, AdmittanceMass] = (float(M_ADM[0, 0]), float(M_ADM[1, 1]))
    D_adm: tuple[AdmittanceDamping, AdmittanceDamping] = (float(D_ADM[0, 0]), float(D_ADM[1, 1]))
    M_handle: tuple[HandleMass, HandleMass] = (0.25, 0.25)
    workspace: tuple[Limits, Limits] = ((-0.2, 0.2), (-0.2, 0.2))
    shoulder_fallback: Position = (0.0, -0.45)
    lead_bands_hz: tuple[BandCutoff, BandCutoff] | None = None

    @model_validator(mode="after")
    def _check(self) -> ApparatusSection:
        if self.lead_bands_hz is not None and not self.lead_bands_hz[0] > self.lead_bands_hz[1]:
            raise ValueError("lead_bands_hz: the first cut-off must be above the second")
        if min(self.M_adm) <= 0 or min(self.D_adm) < 0 or min(self.M_handle) < 0:
            raise ValueError("M_adm must be > 0, D_adm and M_handle >= 0")
        for lo, hi in self.workspace:
            if not lo < hi:
                raise ValueError(f"workspace limits {lo}, {hi} must satisfy min < max")
        if self.stages[0] == self.stages[1]:
            raise ValueError("the two stages must be different devices")
        return self

    def matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``M_adm``, ``D_adm``, ``M_handle`` as (2, 2) diagonal arrays."""
        return np.diag(self.M_adm), np.diag(self.D_adm), np.diag(self.M_handle)


class SafetySection(_Section):
    """Limits of the safety supervisor (always on).

    Attributes
    ----------
    speed_limit : float
        Handle speed limit while the apparatus moves by itself (position
        mode), m/s: 0.25 m/s, the collaborative-robot speed limit.
    admittance_speed_limit : float
        Handle speed limit while the participant drives the handle
        (admittance mode), m/s. An ordinary reach with a perturbation comes close
        to the position-mode limit, so this one is a runaway guard, not a
        collaborative-robot limit.
    force_limit : float
        Limit of the horizontal force on the sensor, N.
    stale_after_s : float
        Watchdog: a sensor or stage whose readings do not change for this
        long trips the supervisor, s.
    hold_s : float
        After a trip the stages hold their position this long, then are
        disabled, s.
    markers_lost_after_s : float
        During a trial, a motion-capture marker of the apparatus missing for
        this long, or no new frame for this long, trips the supervisor
        (``motion_capture``), s. Single dropped frames do not trip.
    """

    speed_limit: real(gt=0.0, le=2.0) = 0.25
    admittance_speed_limit: real(gt=0.0, le=5.0) = 1.0
    force_limit: real(gt=0.0, le=500.0) = 100.0
    stale_after_s: real(gt=0.0, le=10.0) = 0.01
    hold_s: real(ge=0.0, le=60.0) = 0.2
    markers_lost_after_s: real(gt=0.0, le=60.0) = 0.5
