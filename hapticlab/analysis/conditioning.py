"""Signal conditioning: from session trials to smoothed kinematics and forces.

Every signal goes through the 7th-order Savitzky-Golay filter of about 50 Hz
cut-off (section 2.4.1). Jerks are its third derivative of the positions
(never repeated differences of raw positions, which amplify the 1 um encoder
noise by orders of magnitude); positions, velocities, accelerations and forces
get the same effective response (see :func:`window_kinematics`), so the
relations between them hold after filtering. Positions are moved to the
shoulder frame (origin at the shoulder, eq 21-22). The external force on the
arm is

- measured by the force sensor, ``u_ext = -(f_sensor + M_handle xdd)``, in
  position mode and, by default, in admittance mode (it does not assume that
  the apparatus renders the admittance exactly);
- or, in admittance mode on request (``force_source="admittance"``, the
  paper's eq 25-26), ``u_ext = u_pert - (M_adm + M_handle) xdd - D_adm xd``,
  which assumes the apparatus renders the admittance exactly.

The estimated *unperturbed* force of the isolation methods is eq 25-26 with
``u_pert = 0`` on the estimated kinematics either way (it cannot be measured).

Only the windows that the estimation needs are kept (from half a filter
window before the perturbation onset on); jerks are kept for whole records,
since the high-pass filter of the feedback jerk isolation must run over
records that start at rest.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate import cumulative_trapezoid

from hapticlab.analysis.choices import FORCE_SOURCES
from hapticlab.analysis.savgol import POLYORDER, savgol_filter_batch, savgol_window_for_cutoff
from hapticlab.session.model import Apparatus, Session, Trial

BATCH_TRIALS = 32
"""Trials filtered per FFT batch (bounds peak memory)."""


@dataclass
class Kinematics:
    """Endpoint kinematics and external force over a stack of windows.

    All arrays have shape (n_trials, n_samples, 2), shoulder frame, SI units:
    position (m), velocity (m/s), acceleration (m/s^2), external force on the
    arm (N).
    """

    x: np.ndarray
    xd: np.ndarray
    xdd: np.ndarray
    u_ext: np.ndarray

    def __getitem__(self, item) -> Kinematics:
        return Kinematics(self.x[item], self.xd[item], self.xdd[item], self.u_ext[item])

    def truncate(self, n_samples: int) -> Kinematics:
        """The first ``n_samples`` of every window."""
        s = slice(0, n_samples)
        return Kinematics(self.x[:, s], self.xd[:, s], self.xdd[:, s], self.u_ext[:, s])


@dataclass
class ConditionedTask:
    """Smoothed signals of one task, ready for isolation and estimation.

    Attributes
    ----------
    task : str
    mode : str
        Interaction mode of the task's trials (``admittance`` or ``position``).
    dt : float
        Sample period in s.
    index : (n,) int array
        Execution index of each perturbed trial, in execution order.
    onset : (n,) int array
        Onset sample of each perturbed trial in its record.
    angle : (n,) array
        Perturbation angle in rad.
    block : (n,) int array
    posture : (n, 2) array
        Static task: posture in the shoulder frame (m); NaN otherwise.
    twin : (n,) int array
        Execution index of the unperturbed twin, -1 if none.
    lead : int
        Samples kept before each onset. Windows start ``lead`` samples before
        the onset: the symmetric Savitzky-Golay filter spreads the onset
        backwards by half its window, so the smoothed perturbed and
        unperturbed signals are identical only up to ``onset - lead``. That
        sample (window sample 0) is the reference instant where the
        variational state is zero; the estimation interval starts at window
        sample ``lead`` (the onset).
    window : Kinematics
        Measured kinematics of the perturbed trials from ``onset - lead``,
        (n, lead + W, 2).
    u_pert : (n, lead + W, 2) array
        Smoothed perturbation force over the same samples (N).
    jerk : list of (N_i, 2) arrays
        Jerk of each perturbed record, whole record (m/s^3); dynamic task
        only (empty for the static task, whose reference needs no jerk).
    up_index : (m,) int array
        Execution index of each unperturbed trial.
    up_jerk : list of (N_i, 2) arrays
        Jerks of the unperturbed records (dynamic task only).
    twin_window : Kinematics or None
        Kinematics of each perturbed trial's twin over the same samples, when
        every perturbed trial has a twin (simulation).
    sg_window : int
        Savitzky-Golay window used, in samples.
    trigger_x2 : float
        Dynamic task: the level (shoulder frame, m) on the trigger axis at
        which the perturbations were triggered, inferred from the records
        (see :func:`trigger_level`); NaN for the static task. The name keeps
        the apparatus' usual axis, x2.
    crossing : (n,) array or None
        Dynamic task: fractional record sample where each perturbed trial's
        raw position on the trigger axis first reaches ``trigger_x2`` (see
        :func:`trigger_crossing`).
    up_crossing : (m,) array or None
        The same for each unperturbed trial (NaN if it never reaches it).
    force_source : str
        Where ``window.u_ext`` came from (see :data:`FORCE_SOURCES`).
    trigger_axis : int
        Axis whose position the trigger crossings are read from (1 = x2, the
        apparatus' trigger; 0 = x1 for reaches that move along x1, see
        :func:`trigger_axis`).
    trigger_sign : float
        +1 if the reaches move towards positive values on that axis, -1 if
        towards negative ones (crossings are read on ``sign * x``).
    """

    task: str
    mode: str
    dt: float
    index: np.ndarray
    onset: np.ndarray
    angle: np.ndarray
    block: np.ndarray
    posture: np.ndarray
    twin: np.ndarray
    lead: int
    window: Kinematics
    u_pert: np.ndarray
    jerk: list
    up_index: np.ndarray
    up_jerk: list
    twin_window: Kinematics | None
    sg_window: int
    trigger_x2: float = float("nan")
    crossing: np.ndarray | None = None
    up_crossing: np.ndarray | None = None
    force_source: str = "sensor"
    trigger_axis: int = 1
    trigger_sign: float = 1.0

    @property
    def n_perturbed(self) -> int:
        return int(self.index.size)

    @property
    def n_window(self) -> int:
        """Samples per window (lead included)."""
        return int(self.window.x.shape[1])

    @property
    def window_start(self) -> np.ndarray:
        """Record sample of window sample 0 for each perturbed trial."""
        return self.onset - self.lead


def external_force(
    mode: str,
    xd: np.ndarray,
    xdd: np.ndarray,
    f_sensor: np.ndarray,
    u_pert: np.ndarray,
    apparatus: Apparatus,
    source: str = "sensor",
) -> np.ndarray:
    """External force on the arm's endpoint in N.

    Admittance mode, eq 25-26: ``u_ext = u_pert - u_adm - M_handle xdd`` with
    ``u_adm = M_adm xdd + D_adm xd``; this assumes the apparatus renders the
    admittance exactly. Position mode (handle moved by the stages), and
    admittance mode with ``source="sensor"``: ``u_ext = -(f_sensor + M_handle
    xdd)``, the force the sensor measured, whatever the rendering.

    Parameters
    ----------
    mode : str
    xd, xdd, f_sensor, u_pert : (..., 2) arrays
        Velocity (m/s), acceleration (m/s^2), sensor force (N), perturbation
        force (N).
    apparatus : Apparatus
    source : {"admittance", "sensor"}
        See :data:`FORCE_SOURCES` (admittance mode only).
    """
    if source not in FORCE_SOURCES:
        raise ValueError(f"unknown force source {source!r}; known: {', '.join(FORCE_SOURCES)}")
    if mode == "admittance" and source == "admittance":
        M = apparatus.M_adm + apparatus.M_handle
        return u_pert - xdd @ M.T - xd @ apparatus.D_adm.T
    if mode in ("position", "admittance"):
        return -(f_sensor + xdd @ apparatus.M_handle.T)
    raise ValueError(f"unknown interaction mode {mode!r}")


def unperturbed_force(
    mode: str, xd: np.ndarray, xdd: np.ndarray, apparatus: Apparatus
) -> np.ndarray:
    """Unperturbed external force from unperturbed kinematics, eq 25-26 with u_pert = 0.

    Only defined for admittance mode, where the force follows from the
    kinematics; in position mode the force must be measured.
    """
    if mode != "admittance":
        raise ValueError("the unperturbed force follows from kinematics only in admittance mode")
    M = apparatus.M_adm + apparatus.M_handle
    return -(xdd @ M.T) - xd @ apparatus.D_adm.T


def _jerks(trials: list[Trial], session: Session, sg_window: int) -> list[np.ndarray]:
    """Savitzky-Golay jerk (third derivative) of whole records, shoulder frame, m/s^3."""
    out: list[np.ndarray] = []
    shoulder = session.arm.shoulder
    for start in range(0, len(trials), BATCH_TRIALS):
        chunk = trials[start : start + BATCH_TRIALS]
        filtered = savgol_filter_batch([t.x - shoulder for t in chunk], session.dt, (3,), sg_window)
        out += [f[0] for f in filtered]
    return out


def advanced(signal: np.ndarray, lo: int, hi: int, shift: float) -> np.ndarray:
    """``signal`` at the fractional samples ``lo + shift ... hi - 1 + shift`` along axis 0.

    Four-point (cubic) Lagrange interpolation, exact for cubic polynomials;
    sampled at 1 kHz its error is 6e-6 of a 20 Hz and 1e-4 of a 40 Hz
    sinusoid's amplitude. Samples beyond the record's ends repeat the end samples. The
    analysis advances ``f_sensor`` by the session's ``force_delay_s`` with it,
    so that the force lines up with the positions.

    Parameters
    ----------
    signal : (N, ...) array
    lo, hi : int
        Output samples ``[lo, hi)``.
    shift : float
        Advance in samples (>= 0: later samples).
    """
    base = np.floor(shift)
    mu = shift - base
    idx = np.arange(lo, hi) + int(base)
    if mu == 0.0:
        return signal[np.clip(idx, 0, signal.shape[0] - 1)]
    last = signal.shape[0] - 1
    taps = [signal[np.clip(idx + k, 0, last)] for k in (-1, 0, 1, 2)]
    w = (
        -mu * (mu - 1.0) * (mu - 2.0) / 6.0,
        (mu + 1.0) * (mu - 1.0) * (mu - 2.0) / 2.0,
        -(mu + 1.0) * mu * (mu - 2.0) / 2.0,
        (mu + 1.0) * mu * (mu - 1.0) / 6.0,
    )
    return w[0] * taps[0] + w[1] * taps[1] + w[2] * taps[2] + w[3] * taps[3]


def repeated_integral(signal: np.ndarray, times: int, dt: float) -> np.ndarray:
    """``signal`` integrated ``times`` times along axis 0 (trapezoidal, zero initial values)."""
    for _ in range(times):
        signal = cumulative_trapezoid(signal, dx=dt, axis=0, initial=0.0)
    return signal


def window_kinematics(
    trials: list[Trial],
    session: Session,
    starts: np.ndarray,
    n: int,
    sg_window: int,
    force_source: str = "sensor",
) -> tuple[Kinematics, np.ndarray]:
    """Smoothed kinematics and forces over the windows ``[start, start + n)``.

    One effective low-pass for every signal: position, velocity, acceleration
    and the forces are each the third Savitzky-Golay derivative of the signal
    integrated 3, 2, 1 and 3 times, so they all get exactly the frequency
    response that the jerk gets from the third-derivative filter
    (``H_3(w) / (i w)^3``, -3 dB near 47 Hz). Every linear relation between
    them then holds between the filtered signals as it does between the true
    ones: the derivative chain, the integration of the feedback jerk, Newton's
    law of eq 1 and the admittance of eq 25-26. (The smoothing and derivative
    filters of a 7th-order, 50 Hz Savitzky-Golay filter differ by 3-10 % at the
    20-40 Hz of the dynamic perturbation; mixing them, as filtering each signal
    with its own derivative order does, breaks eq 25 by that much.)

    Each window is filtered from a segment extended by half a filter window on
    both sides (clipped at the record's ends, where the filter's edge fit
    applies), so the values inside equal those of filtering the whole record.
    """
    half = sg_window // 2
    dt = session.dt
    shift = session.apparatus.force_delay_s / dt  # f_sensor lags x by this
    modes = {t.mode for t in trials}
    if len(modes) != 1:
        raise ValueError(f"trials of one task mix interaction modes {sorted(modes)}")
    segments, offsets = [], []
    for t, a in zip(trials, starts, strict=True):
        lo, hi = max(0, int(a) - half), min(t.n_samples, int(a) + n + half)
        pos = t.x[lo:hi] - session.arm.shoulder
        f_sensor = t.f_sensor[lo:hi] if shift == 0.0 else advanced(t.f_sensor, lo, hi, shift)
        forces = np.hstack([f_sensor, t.u_pert[lo:hi]])
        segments.append(
            np.hstack(
                [
                    repeated_integral(pos, 3, dt),
                    repeated_integral(pos, 2, dt),
                    repeated_integral(pos, 1, dt),
                    repeated_integral(forces, 3, dt),
                ]
            )
        )
        offsets.append(int(a) - lo)
    x, xd, xdd, f, up = (np.empty((len(trials), n, 2)) for _ in range(5))
    for start in range(0, len(trials), BATCH_TRIALS):
        chunk = slice(start, start + BATCH_TRIALS)
        filtered = savgol_filter_batch(segments[chunk], dt, (3,), sg_window)
        for i, (d, o) in enumerate(zip(filtered, offsets[chunk], strict=True), start):
            w = d[0][o : o + n]
            x[i], xd[i], xdd[i], f[i], up[i] = (w[:, 2 * k : 2 * k + 2] for k in range(5))
    u_ext = external_force(modes.pop(), xd, xdd, f, up, session.apparatus, force_source)
    return Kinematics(x, xd, xdd, u_ext), up


def trigger_crossing(x2: np.ndarray, level: float) -> float:
    """Fractional sample where ``x2`` first reaches ``level`` (linear interpolation).

    Returns NaN if it never does, 0 if it starts there. A trigger on sampled
    positions fires at ``ceil`` of this value.
    """
    above = np.flatnonzero(x2 >= level)
    if above.size == 0:
        return float("nan")
    k = int(above[0])
    if k == 0:
        return 0.0
    a, b = x2[k - 1], x2[k]
    return k - 1 + float((level - a) / (b - a))


def trigger_level(x2_before: np.ndarray, x2_at: np.ndarray) -> float:
    """The trigger's x2 level (m) from the perturbed trials' positions around onset.

    A trigger that fires at the first sample with ``x2 >= level`` puts the
    level in ``(x2[onset - 1], x2[onset]]`` for every trial: the midpoint of
    the intersection of these intervals is returned. If they do not
    intersect (a trigger on delayed or differently filtered positions), the
    median of the trials' midpoints. The analysis thereby needs neither the
    protocol nor the rig, only the recorded positions.

    Parameters
    ----------
    x2_before, x2_at : (n,) arrays
        Raw x2 (shoulder frame, m) one sample before and at each onset.
    """
    lo, hi = float(np.max(x2_before)), float(np.min(x2_at))
    if lo < hi:
        return 0.5 * (lo + hi)
    return float(np.median(0.5 * (x2_before + x2_at)))


def trigger_axis(displacement: np.ndarray) -> tuple[int, float]:
    """Axis and direction the reaches move along, from their displacements to onset.

    The apparatus triggers on x2 (a forward reach); a reach along x1 (left to
    right) hardly moves x2, and its crossings must be read on x1. The axis
    with the larger mean absolute displacement from record start to onset
    wins, x2 on a tie.

    Parameters
    ----------
    displacement : (n, 2) array
        ``x[onset] - x[0]`` of each perturbed trial (m).

    Returns
    -------
    axis : int
        0 (x1) or 1 (x2).
    sign : float
        Sign of the mean displacement along it (+1 when it is zero).
    """
    mean = np.abs(np.asarray(displacement, dtype=float)).mean(axis=0)
    axis = 0 if mean[0] > mean[1] else 1
    return axis, -1.0 if np.mean(displacement[:, axis]) < 0.0 else 1.0


def condition_task(
    session: Session,
    task: str,
    window_s: float,
    sg_window: int | None = None,
    force_source: str = "sensor",
) -> ConditionedTask:
    """Smooth one task's trials and cut the estimation windows.

    Parameters
    ----------
    session : Session
    task : str
        ``"static"`` or ``"dynamic"``.
    window_s : float
        Duration to keep after every onset in s (the longest T_est needed).
    sg_window : int, optional
        Savitzky-Golay window in samples; default: 50 Hz cut-off at the
        session's sample rate.

    Raises
    ------
    ValueError
        If the task has no perturbed trial or a record ends before the window.
    """
    if sg_window is None:
        sg_window = savgol_window_for_cutoff(session.sample_rate_hz, 50.0, POLYORDER)
    trials = session.trials(task)
    pert = [t for t in trials if t.perturbed]
    unpert = [t for t in trials if not t.perturbed]
    if not pert:
        raise ValueError(f"{session.path}: the {task} task has no perturbed trial")
    lead = sg_window // 2
    n_win = int(round(window_s * session.sample_rate_hz)) + 1
    early = [t for t in pert if t.onset < lead]
    if early:
        raise ValueError(
            f"{session.path}: trial {early[0].name} has its onset {early[0].onset} samples after "
            f"the record start; the analysis needs at least {lead}"
        )
    short = [t for t in pert if t.onset + n_win > t.n_samples]
    if short:
        t = short[0]
        raise ValueError(
            f"{session.path}: trial {t.name} ends {t.n_samples - t.onset} samples after its "
            f"onset; the analysis needs {n_win} ({window_s * 1e3:.0f} ms)"
        )
    onset = np.array([t.onset for t in pert])
    starts = onset - lead
    window, u_pert = window_kinematics(pert, session, starts, lead + n_win, sg_window, force_source)
    need_jerk = task == "dynamic"
    jerk = _jerks(pert, session, sg_window) if need_jerk else []
    up_jerk = _jerks(unpert, session, sg_window) if need_jerk else []

    twin = np.array([-1 if t.twin is None else t.twin for t in pert])
    twin_window = None
    if np.all(twin >= 0):
        by_index = {t.index: t for t in unpert}
        missing = [int(i) for i in twin if int(i) not in by_index]
        if missing:
            raise ValueError(f"{session.path}: twin trial {missing[0]} is not an unperturbed trial")
        twins = [by_index[int(i)] for i in twin]
        if all(tw.n_samples >= o + n_win for tw, o in zip(twins, onset, strict=True)):
            # twins (simulation only) that end before the window give no truth to compare
            twin_window, _ = window_kinematics(
                twins, session, starts, lead + n_win, sg_window, force_source
            )
    shoulder = session.arm.shoulder
    level, crossing, up_crossing = float("nan"), None, None
    axis, sign = 1, 1.0
    if need_jerk:
        axis, sign = trigger_axis(np.array([t.x[t.onset] - t.x[0] for t in pert]))

        def along(t, stop=None):  # raw position on the trigger axis, towards the goal
            return sign * (t.x[:stop, axis] - shoulder[axis])

        level = trigger_level(
            np.array([along(t)[t.onset - 1] for t in pert]),
            np.array([along(t)[t.onset] for t in pert]),
        )
        crossing = np.array([trigger_crossing(along(t, t.onset + 1), level) for t in pert])
        crossing = np.where(np.isnan(crossing), onset.astype(float), crossing)
        up_crossing = np.array([trigger_crossing(along(t), level) for t in unpert])
    posture = np.array(
        [t.posture - shoulder if t.posture is not None else [np.nan, np.nan] for t in pert]
    )
    return ConditionedTask(
        task=task,
        mode=pert[0].mode,
        dt=session.dt,
        index=np.array([t.index for t in pert]),
        onset=onset,
        angle=np.array([t.angle for t in pert]),
        block=np.array([t.block for t in pert]),
        posture=posture,
        twin=twin,
        lead=lead,
        window=window,
        u_pert=u_pert,
        jerk=jerk,
        up_index=np.array([t.index for t in unpert], dtype=int),
        up_jerk=up_jerk,
        twin_window=twin_window,
        sg_window=sg_window,
        trigger_x2=level,
        crossing=crossing,
        up_crossing=up_crossing,
        force_source=force_source,
        trigger_axis=axis,
        trigger_sign=sign,
    )
