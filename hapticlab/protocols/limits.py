"""Is a protocol possible on a rig? :func:`check_against_rig` (``docs/protocols.md``).

The protocol gives positions in the shoulder frame; the rig's workspace is in
the apparatus frame. A point ``x`` of the protocol is at ``shoulder + x`` on
the apparatus, ``shoulder`` being the shoulder position in the apparatus
frame. Before a participant is seated that is the rig's
``apparatus.shoulder_fallback``; the shoulder actually used at run time is
measured by motion capture, and the runner calls :func:`check_against_rig`
again with the measured ``shoulder``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hapticlab.apparatus.config import ApparatusSection
from hapticlab.config import ConfigError, FieldPath
from hapticlab.perturbation import direction, force_profile, position_profile
from hapticlab.protocols.schema import DynamicTask, LoadedProtocol, StaticTask, first_present
from hapticlab.rig import RigFile

MINIMUM_JERK_PEAK = 1.875
"""Peak speed of a minimum-jerk reach in units of distance / duration."""


class _Context:
    """What the checks need: the protocol's source, the rig's limits and names for messages."""

    def __init__(
        self, loaded: LoadedProtocol, rig: RigFile, rig_file: str, shoulder: np.ndarray, how: str
    ) -> None:
        self.source = loaded.source
        self.rig = rig
        self.rig_file = rig_file
        self.shoulder = shoulder
        self.how = how
        self.workspace = np.asarray(rig.apparatus.workspace, dtype=float)

    def error(self, path: FieldPath, problem: str, *also: FieldPath) -> ConfigError:
        return self.source.error(path, problem, at=first_present(self.source, path, *also))

    def inside(self, point_apparatus: np.ndarray) -> bool:
        lo, hi = self.workspace[:, 0], self.workspace[:, 1]
        return bool(np.all(point_apparatus >= lo) and np.all(point_apparatus <= hi))

    def where(self) -> str:
        (a, b), (c, d) = self.workspace
        return (
            f"outside the workspace x1 in [{a:g}, {b:g}] m, x2 in [{c:g}, {d:g}] m "
            f"(apparatus.workspace of {self.rig_file}; shoulder at {_fmt(self.shoulder)} m "
            f"in the apparatus frame, {self.how})"
        )


def _fmt(p: Any) -> str:
    return "(" + ", ".join(f"{float(v):.4g}" for v in p) + ")"


def _peak_force_per_newton(T_p1: float, rate_hz: float, app: ApparatusSection) -> float:
    """Peak |u| of the normalised force profile over both axes' admittance (first peak = 1)."""
    return max(
        float(np.abs(force_profile(T_p1, rate_hz, m, d)[0]).max())
        for m, d in zip(app.M_adm, app.D_adm, strict=True)
    )


def _peak_speed_per_newton(T_p1: float, rate_hz: float, app: ApparatusSection) -> float:
    """Peak speed of the free admittance under a 1 N perturbation, over both axes, m/s."""
    return max(
        float(np.abs(force_profile(T_p1, rate_hz, m, d)[1].vel).max())
        for m, d in zip(app.M_adm, app.D_adm, strict=True)
    )


def _check_static(task: StaticTask, ctx: _Context) -> None:
    p = ("static",)
    pert = task.perturbation
    kin = position_profile(pert.amplitude, pert.T_p1, ctx.rig.rate_hz)
    extremes = (float(kin.pos.max()), float(kin.pos.min()))
    units = direction(task.angles_rad)  # (n_angles, 2)
    for i, posture in enumerate(task.posture_array):
        at = ctx.shoulder + posture
        path = (*p, "postures", i)
        if not ctx.inside(at):
            problem = f"posture {_fmt(posture)} m is at {_fmt(at)} m, {ctx.where()}"
            raise ctx.error(path, problem)
        for extreme in extremes:
            reach = at + extreme * units
            for k in range(units.shape[0]):
                if not ctx.inside(reach[k]):
                    problem = (
                        f"the {pert.amplitude * 1e3:g} mm perturbation at "
                        f"{task.angles_deg[k]:g} deg from posture {_fmt(posture)} m takes the "
                        f"handle to {_fmt(reach[k])} m, {ctx.where()}"
                    )
                    raise ctx.error(path, problem)
    speed = float(np.abs(kin.vel).max())
    limit = ctx.rig.safety.speed_limit
    if speed > limit:
        problem = (
            f"the position perturbation (amplitude {pert.amplitude:g} m, T_p1 {pert.T_p1:g} s) "
            f"peaks at {speed:.4g} m/s, above safety.speed_limit = {limit:g} m/s of "
            f"{ctx.rig_file}"
        )
        raise ctx.error((*p, "perturbation", "amplitude"), problem, (*p, "perturbation", "T_p1"))


def _check_dynamic(task: DynamicTask, ctx: _Context) -> None:
    p = ("dynamic",)
    for name in ("start", "goal"):
        point = np.asarray(getattr(task, name), dtype=float)
        at = ctx.shoulder + point
        if not ctx.inside(at):
            problem = f"{name} {_fmt(point)} m is at {_fmt(at)} m, {ctx.where()}"
            raise ctx.error((*p, name), problem)
    pert = task.perturbation
    app, safety, rate = ctx.rig.apparatus, ctx.rig.safety, ctx.rig.rate_hz
    force = pert.amplitude * _peak_force_per_newton(pert.T_p1, rate, app)
    if force > safety.force_limit:
        problem = (
            f"the perturbation force peaks at {force:.4g} N, above safety.force_limit = "
            f"{safety.force_limit:g} N of {ctx.rig_file}"
        )
        raise ctx.error((*p, "perturbation", "amplitude"), problem)
    distance = float(np.hypot(*(np.subtract(task.goal, task.start))))
    reach_speed = MINIMUM_JERK_PEAK * distance / task.movement_duration
    pert_speed = pert.amplitude * _peak_speed_per_newton(pert.T_p1, rate, app)
    limit = safety.admittance_speed_limit
    if reach_speed + pert_speed > limit:
        problem = (
            f"a minimum-jerk reach of {distance:g} m in {task.movement_duration:g} s peaks at "
            f"{reach_speed:.3g} m/s and the perturbation adds up to {pert_speed:.3g} m/s: "
            f"above safety.admittance_speed_limit = {limit:g} m/s of {ctx.rig_file}"
        )
        if reach_speed > limit:
            raise ctx.error((*p, "movement_duration"), problem)
        raise ctx.error((*p, "perturbation", "amplitude"), problem)


def check_against_rig(
    loaded: LoadedProtocol,
    rig_spec: Any,
    shoulder: Any = None,
    rig_file: str | None = None,
) -> None:
    """Check that the protocol can run on the rig.

    Checks, with ``shoulder`` (apparatus frame) added to every protocol
    position: every static posture, and the farthest points of its position
    perturbation at every angle (``posture + peak displacement * direction``),
    lie inside ``apparatus.workspace``; the static perturbation's peak speed
    is at most ``safety.speed_limit``; the dynamic start and goal lie inside
    the workspace; the dynamic perturbation's peak force (``amplitude`` times
    the peak of the normalised profile for the rig's ``M_adm``, ``D_adm``) is
    at most ``safety.force_limit``; a minimum-jerk reach of the instructed
    duration plus the perturbation's free-admittance speed stays below
    ``safety.admittance_speed_limit``.

    Parameters
    ----------
    loaded : LoadedProtocol
        The protocol (its source gives the lines of the errors).
    rig_spec : RigFile or Rig
        The rig's validated file, or a :class:`~hapticlab.rig.Rig` (then its
        file name is used in messages).
    shoulder : (float, float), optional
        The shoulder in the apparatus frame, m. Default: the rig's
        ``apparatus.shoulder_fallback``. At run time the shoulder is measured
        by motion capture and the runner checks again with the measured one.
    rig_file : str, optional
        Name of the rig file for messages (default: from a ``Rig``, else
        "the rig file").

    Raises
    ------
    ConfigError
        At the offending protocol field (``static.postures.2``,
        ``dynamic.perturbation.amplitude``, ...), naming the rig's limit and file.
    """
    spec = getattr(rig_spec, "spec", rig_spec)
    if not isinstance(spec, RigFile):
        raise TypeError(f"rig_spec must be a RigFile or a Rig, not {type(rig_spec).__name__}")
    if rig_file is None:
        where = getattr(rig_spec, "path", None) or getattr(
            getattr(rig_spec, "source", None), "file", None
        )
        rig_file = f"rig file {where}" if where else "the rig file"
    else:
        rig_file = f"rig file {rig_file}"
    if shoulder is None:
        point, how = (
            np.asarray(spec.apparatus.shoulder_fallback, dtype=float),
            ("apparatus.shoulder_fallback"),
        )
    else:
        point, how = np.asarray(shoulder, dtype=float).reshape(2), "measured"
    ctx = _Context(loaded, spec, rig_file, point, how)
    protocol = loaded.spec
    for task in protocol.tasks:
        if task == "static" and protocol.static is not None:
            _check_static(protocol.static, ctx)
        if task == "dynamic" and protocol.dynamic is not None:
            _check_dynamic(protocol.dynamic, ctx)


__all__ = ["check_against_rig"]
