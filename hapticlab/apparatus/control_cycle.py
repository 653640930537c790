"""The manipulandum's control cycle after the readings, compiled (numba, cached).

:func:`control_cycle` is the one implementation of what a cycle of
:meth:`hapticlab.apparatus.manipulandum.Manipulandum.step` computes between reading the
devices and commanding them: the supervisor's limits and watchdogs
(:func:`hapticlab.apparatus.safety.limits_and_watchdogs`), the perturbation force of
the cycle, and the setpoints of the mode: eq 26 and its lead
(:func:`~hapticlab.apparatus.admittance.zoh_step`,
:func:`~hapticlab.apparatus.admittance.ramp_lead`), a path's row (with the bumpless
rejoin after a stall), the hold. What needs Python (a trip's message, the band-split
lead, disabling the stages, the devices) it leaves to the manipulandum and says so in
its return code.

The manipulandum's per-cycle state lives in one float64 array, the *control buffer*
(offsets ``C_...``), and the recorded sample in its row (offsets ``ROW_...``, the
order of :data:`hapticlab.apparatus.manipulandum.RECORD_CHANNELS`). Only
:func:`control_cycle` is compiled on its own; the functions it calls are compiled into
it (``register_jitable``), which keeps numba's first compilation short.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numba.extending import register_jitable

from hapticlab.apparatus.admittance import ramp_lead, zoh_step
from hapticlab.apparatus.safety import STORE_SIZE, limits_and_watchdogs
from hapticlab.model.setpoint import quintic_segment, reference_state

# the modes (hapticlab.apparatus.manipulandum.Mode)
DISABLED, HOLD, POSITION, ADMITTANCE, TRIPPED, STOPPED = 0, 1, 2, 3, 4, 5

# ---------------------------------------------------------------------- the sample's row
ROW_T, ROW_X, ROW_V, ROW_X_CMD, ROW_V_CMD, ROW_WRENCH, ROW_U_PERT = 0, 1, 3, 5, 7, 9, 15
"""Offsets of t, x (2), v (2), x_cmd (2), v_cmd (2), wrench (6) and u_pert (2) in the row."""
ROW_MODE, ROW_COUNTER = 17, 18
"""Offsets of the mode and the sensor counter in the row."""

# ---------------------------------------------------------------------- the control buffer
C_MODE = 0
"""The mode (an int)."""
C_T, C_K = 1, 2
"""This cycle's time (s) and index (inputs)."""
C_STALL = 4
"""How late this cycle is beyond a period after the previous one, s (0: no stall)."""
C_PERT_ON, C_PERT_I, C_PERT_T0, C_ONSET = 9, 10, 11, 12
"""A perturbation armed or running (1), the index of its next sample (-1: not fired),
its start time (s), the cycle it fired in (-1: not yet)."""
C_TRIG_ON, C_TRIG_AXIS, C_TRIG_X = 13, 14, 15
"""The perturbation waits for a trigger (1): the axis and the threshold (m)."""
C_PATH_I, C_PATH_T0 = 16, 17
"""The index of the path's next row and the path's start time (s)."""
C_REJOIN, C_SEG1, C_SEG2 = 18, 19, 30
"""A rejoin in progress (1) and its two offset segments (11 values each,
:mod:`hapticlab.model.setpoint`)."""
C_RATE, C_PERIOD, C_LEAD, C_RAMP, C_BANDS, C_REJOIN_S, C_MAX_REJOIN = 41, 42, 43, 44, 45, 46, 47
"""Loop rate (Hz), period (s), the admittance's lead (s), 1: lead with the perturbation's
rate (a setpoint delay), 1: the band-split lead, the rejoin's duration and the longest
stall that rejoins (s)."""
C_TRIP_UNTIL = 48
"""After a trip, the time at which the stages are disabled (s)."""
C_RESTART = 49
"""1: after a stall the admittance restarts on the drives' reference (0: it goes on as
if no time had passed)."""
C_HOLD, C_F = 50, 52
"""The held position (2, m) and the loop's force (2, N: the measured force)."""
C_SAFETY = 54
"""The supervisor's store (:data:`hapticlab.apparatus.safety.STORE_SIZE` values: its
limits, then its watchdogs)."""
C_SIZE = C_SAFETY + STORE_SIZE

# ---------------------------------------------------------------------- the matrices
M_A_D, M_B_D, M_A_L, M_G0, M_G1, M_SIZE = 0, 16, 24, 40, 48, 56
"""Offsets in the matrices' array: eq 26 over the cycle's hold ``A_d`` (4, 4) and ``B_d``
(4, 2), the lead's ``A_L`` (4, 4), ``G0`` and ``G1`` (4, 2 each; with a force held,
``A_L, G0`` are the plain lead's and ``G1`` unused), each row-major."""


def pack_matrices(A_d, B_d, A_L, G0, G1) -> np.ndarray:
    """The matrices' array of :func:`control_cycle` (offsets ``M_...``)."""
    return np.concatenate([np.ravel(m) for m in (A_d, B_d, A_L, G0, G1)]).astype(float)


# ---------------------------------------------------------------------- return codes
F_MODE_HOLD = 1
"""The path ended: the mode is HOLD."""
F_WORKSPACE = 2
"""The admittance reference (the command) leaves the workspace: trip, hold."""
F_DISABLE = 4
"""The safe stop's hold is over: disable the stages (no command)."""
F_NO_COMMAND = 8
"""Disabled or stopped: no command."""
F_BANDS = 16
"""The command holds the plain part of the lead: add the band-split lead, then check
the workspace."""
F_RESTARTED = 32
"""The admittance restarted after a stall (reset the band-split lead)."""
LIMIT_FAILED = -1
"""A limit failed (nothing changed): the supervisor names it."""


@njit(cache=True)
def control_cycle(c, t, k, check, stall, counter, saturated, s1, s2, row, mats, path, pert, state):
    """One cycle at time ``t`` (s), index ``k``, from the readings in ``row`` (x, v) and
    ``c`` (the loop's force) to the command in ``row`` (x_cmd, v_cmd), u_pert and the
    row's t, mode and sensor counter.

    ``check``: run the supervisor's limits and watchdogs; ``stall``: s late (0: none);
    ``counter``, ``saturated``: the sensor's; ``s1``, ``s2``: the stages' feedback
    timestamps. ``mats``: the matrices (offsets ``M_...``); ``path``: the path's rows
    ``[x1, x2, xd1, xd2]`` (N, 4); ``pert``: the perturbation force (P, 2) N;
    ``state``: eq 26's state.

    Returns :data:`LIMIT_FAILED`, ``-(1 + code)`` for a stale watchdog
    (:func:`hapticlab.apparatus.safety.watchdog_update`'s code), both before anything
    else changed; otherwise the flags ``F_...`` (0: command the stages).
    """
    c[C_T] = t
    c[C_K] = k
    c[C_STALL] = stall
    row[ROW_T] = t
    row[ROW_COUNTER] = counter
    mode = int(c[C_MODE])
    row[ROW_MODE] = mode
    if check:
        code = limits_and_watchdogs(
            c[C_SAFETY + 8 : C_SAFETY + STORE_SIZE],
            t,
            row[ROW_X],
            row[ROW_X + 1],
            row[ROW_V],
            row[ROW_V + 1],
            c[C_F],
            c[C_F + 1],
            saturated,
            counter,
            s1,
            s2,
            c[C_SAFETY : C_SAFETY + 8],
            mode == ADMITTANCE,
        )
        if code != 0:
            return LIMIT_FAILED if code < 0 else -(1 + code)
    rate = c[C_RATE]
    u = row[ROW_U_PERT : ROW_U_PERT + 2]
    perturbation_sample(c, row, u, pert, t, rate)
    flags = command(c, row, u, path, pert, mats, state)
    row[ROW_MODE] = c[C_MODE]
    return flags


@register_jitable
def perturbation_sample(c, row, u, pert, t, rate):
    """u_pert of this cycle (N): the armed profile's row, indexed by time since it fired
    (a late cycle does not stretch it); it fires at once, or at the first cycle whose
    position on the trigger's axis reaches the threshold."""
    u[0] = 0.0
    u[1] = 0.0
    if c[C_PERT_ON] == 0.0:
        return
    if c[C_PERT_I] < 0.0:
        if c[C_TRIG_ON] != 0.0 and row[ROW_X + int(c[C_TRIG_AXIS])] < c[C_TRIG_X]:
            return
        c[C_PERT_I] = 0.0
        c[C_PERT_T0] = t
        c[C_ONSET] = c[C_K]
    n = pert.shape[0]
    i = max(int(c[C_PERT_I]), int(round((t - c[C_PERT_T0]) * rate)))
    if i >= n:
        c[C_PERT_ON] = 0.0
        return
    u[0] = pert[i, 0]
    u[1] = pert[i, 1]
    c[C_PERT_I] = i + 1
    if i + 1 >= n:
        c[C_PERT_ON] = 0.0


@register_jitable
def command(c, row, u, path, pert, mats, state):
    """The setpoints of the mode into the row's x_cmd, v_cmd (see :func:`control_cycle`)."""
    t = c[C_T]
    mode = int(c[C_MODE])
    stall = c[C_STALL]
    rate = c[C_RATE]
    cmd = row[ROW_X_CMD : ROW_X_CMD + 4]  # x_cmd, v_cmd
    flags = 0
    if mode == ADMITTANCE:
        if stall != 0.0 and c[C_RESTART] != 0.0:
            # bumpless restart: the drives followed their last setpoint extrapolated at
            # the commanded velocity; this cycle's setpoint continues it
            lead = c[C_LEAD]
            for a in range(2):
                state[a] = cmd[a] + cmd[2 + a] * (stall - lead)
            state[2] = cmd[2]
            state[3] = cmd[3]
            flags |= F_RESTARTED
        A_d = mats[M_A_D:M_B_D].reshape((4, 4))
        B_d = mats[M_B_D:M_A_L].reshape((4, 2))
        A_L = mats[M_A_L:M_G0].reshape((4, 4))
        G0 = mats[M_G0:M_G1].reshape((4, 2))
        force = c[C_F : C_F + 2] + u
        state[:] = zoh_step(A_d, B_d, state, force)
        # the band-split lead leads the measured force through its bands (Python)
        led = u if c[C_BANDS] != 0.0 else force
        if c[C_RAMP] != 0.0:
            # over the drives' delay the perturbation's own course is known
            i = int(c[C_PERT_I])
            if c[C_PERT_ON] == 0.0 or i <= 0 or i >= pert.shape[0]:
                force_rate = np.zeros(2)
            else:
                force_rate = (pert[i] - u) * rate
            G1 = mats[M_G1:M_SIZE].reshape((4, 2))
            s = ramp_lead(A_L, G0, G1, state, led, force_rate)
        else:
            s = zoh_step(A_L, G0, state, led)
        cmd[:] = s
        if c[C_BANDS] != 0.0:
            return flags | F_BANDS
        lim = c[C_SAFETY : C_SAFETY + 4]  # the workspace box
        if not (lim[0] <= s[0] <= lim[1] and lim[2] <= s[1] <= lim[3]):
            return flags | F_WORKSPACE
        return flags
    if mode == POSITION:
        # rows are indexed by time, so a late cycle does not slow the path down
        n = path.shape[0]
        p = int(c[C_PATH_I])
        if p == 0:
            c[C_PATH_T0] = t
        i = min(max(p, int(round((t - c[C_PATH_T0]) * rate))), n - 1)
        if stall != 0.0 and p != 0 and stall <= c[C_MAX_REJOIN]:
            rejoin_path(c, cmd, t, stall, path[i])
        if c[C_REJOIN] == 0.0:
            for j in range(4):
                cmd[j] = path[i, j]
        else:
            rejoined(c, cmd, t, path[i])
        c[C_PATH_I] = i + 1
        if i + 1 >= n and c[C_REJOIN] == 0.0:
            c[C_MODE] = HOLD
            flags |= F_MODE_HOLD
        return flags
    if mode == HOLD or mode == TRIPPED:
        cmd[0], cmd[1] = c[C_HOLD], c[C_HOLD + 1]
        cmd[2] = cmd[3] = 0.0
        if mode == TRIPPED and t >= c[C_TRIP_UNTIL]:
            return F_DISABLE
        return flags
    return F_NO_COMMAND


@register_jitable
def rejoin_path(c, cmd, t, stall, xv):
    """Start a bumpless return to the path's row ``xv`` (x, v) after a cycle ``stall`` s
    late: the setpoints carry the offset from the path, starting at the drives'
    extrapolated reference one period on and its velocity and fading to zero over
    ``c[C_REJOIN_S]`` with the drive's own quintic (:func:`quintic_segment`)."""
    T = c[C_REJOIN_S]
    for a in range(2):
        p = cmd[a] + cmd[2 + a] * (stall + c[C_PERIOD]) - xv[a]
        w = cmd[2 + a] - xv[2 + a]
        seg = quintic_segment((t, 0.0, p, w, 0.0, 0.0, 0.0, 0.0, p, w, 0.0), t, T, 0.0, 0.0)
        o = C_SEG1 if a == 0 else C_SEG2
        for j in range(11):
            c[o + j] = seg[j]
    c[C_REJOIN] = 1.0


@register_jitable
def rejoined(c, cmd, t, xv):
    """The path's row ``xv`` (x, v) plus the fading offset of :func:`rejoin_path`."""
    s1 = c[C_SEG1 : C_SEG1 + 11]
    s2 = c[C_SEG2 : C_SEG2 + 11]
    o1, w1, _ = reference_state(s1, t)
    o2, w2, _ = reference_state(s2, t)
    cmd[0], cmd[1] = xv[0] + o1, xv[1] + o2
    cmd[2], cmd[3] = xv[2] + w1, xv[3] + w2
    if t >= s1[0] + s1[1]:
        c[C_REJOIN] = 0.0
