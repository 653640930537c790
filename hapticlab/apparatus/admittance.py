"""The admittance rendered by the apparatus, eq 26, discretised exactly.

The controller integrates the admittance model driven by the measured
force of the handle on the sensor and the perturbation force,

    M_adm xdd_r + D_adm xd_r = f_sensor + u_pert,                     (eq 26)

and the stages track the reference (x_r, xd_r). Since f_sensor = -u_ext -
M_handle xdd (the handle's inertia sits above the sensor), a perfect
rendering gives u_ext = u_pert - u_adm - M_handle xdd, eq 25: the hand feels
M_adm + M_handle and D_adm.

The force is held over one control period (zero-order hold); with state
``s = [x, xd]`` the exact discrete system is ``s_k+1 = A_d s_k + B_d f_k``
with ``A_d = expm(A T)``, ``B_d = int_0^T expm(A t) dt B`` (computed once by
one matrix exponential of the augmented matrix), so the rendered dynamics do
not depend on the loop rate.

:func:`zoh_step` is the one implementation of the discrete eq 26 and of its plain lead,
:func:`ramp_lead` of the lead with the perturbation's rate: plain NumPy for
:class:`AdmittanceModel`, compiled into the manipulandum's control cycle
(:mod:`hapticlab.apparatus.control_cycle`, ``register_jitable``). Their matrix products
are ``np.dot``, which numba hands to the same BLAS ``gemv`` as NumPy, so compiled and
in Python they give the same bits.
"""

from __future__ import annotations

import numpy as np
from numba.extending import register_jitable
from scipy import signal
from scipy.linalg import expm


@register_jitable
def zoh_step(A_d, B_d, state, force):
    """``A_d s + B_d f``: eq 26 over one hold (or the state a lead ahead, with the lead's
    matrices), a new array."""
    return np.dot(A_d, state) + np.dot(B_d, force)


@register_jitable
def ramp_lead(A_L, G0, G1, state, force, force_rate):
    """``e^{AL} s + G0 f + G1 df/dt``: the state a lead ahead with a force ramp (see
    :meth:`AdmittanceModel.lead_ramp`), a new array."""
    return np.dot(A_L, state) + np.dot(G0, force) + np.dot(G1, force_rate)


class AdmittanceModel:
    """Exact zero-order-hold discretisation of eq 26 (SI units).

    Parameters
    ----------
    M_adm : (2, 2) array
        Admittance inertia, kg (positive definite).
    D_adm : (2, 2) array
        Admittance damping, N s/m.
    period : float
        Control period T in s.
    lead_s : float, optional
        How far ahead :meth:`lead` commands the reference, s: half a period
        (the zero-order hold's delay) plus the stages' setpoint delay
        (a CiA 402 drive applies a synchronous RPDO at the next SYNC).
        Default half a period.
    """

    def __init__(
        self, M_adm: np.ndarray, D_adm: np.ndarray, period: float, lead_s: float | None = None
    ) -> None:
        M = np.asarray(M_adm, dtype=float)
        D = np.asarray(D_adm, dtype=float)
        Minv = np.linalg.inv(M)
        A = np.zeros((4, 4))
        A[:2, 2:] = np.eye(2)
        A[2:, 2:] = -Minv @ D
        B = np.zeros((4, 2))
        B[2:] = Minv
        self._A, self._B = A, B
        self.A_d, self.B_d = self.discretise(period)
        self.M_inv = Minv
        self.D = D
        self.period = float(period)
        self.lead_s = 0.5 * self.period if lead_s is None else float(lead_s)
        # the lead's matrices now, not in the first admittance cycle: that first
        # discretisation took 12-105 ms there (a late cycle at every first reach)
        self._half = self.discretise(self.lead_s)
        self.state = np.zeros(4)
        """Reference ``[x1, x2, xd1, xd2]`` in m and m/s (apparatus frame)."""

    def reset(self, position: np.ndarray, velocity: np.ndarray | None = None) -> None:
        """Start the reference at ``position`` (m) and ``velocity`` (m/s, default rest)."""
        self.state[:2] = position
        self.state[2:] = 0.0 if velocity is None else velocity

    def acceleration(self, force: np.ndarray) -> np.ndarray:
        """Reference acceleration ``M_adm^-1 (f - D_adm xd_r)`` now, m/s^2."""
        return self.M_inv @ (force - self.D @ self.state[2:])

    def discretise(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """``A_d, B_d`` for a hold of ``dt`` s (matrix exponential of the augmented system)."""
        aug = np.zeros((6, 6))
        aug[:4, :4] = self._A * dt
        aug[:4, 4:] = self._B * dt
        E = expm(aug)
        # contiguous copies: the same values, faster products in the cycle
        return np.ascontiguousarray(E[:4, :4]), np.ascontiguousarray(E[:4, 4:])

    def lead_ramp(self, force: np.ndarray, force_rate: np.ndarray) -> np.ndarray:
        """The state :attr:`lead_s` ahead with the force ``force + force_rate * s``.

        A first-order hold over the lead: ``x(L) = e^{AL} x + G0 f + G1 df/dt``
        with ``G0 = int_0^L e^{As} B ds`` and ``G1 = int_0^L e^{A(L-s)} B s ds``
        (one matrix exponential of the system augmented by the force and its
        rate). The manipulandum passes the perturbation's rate, which its
        profile knows in advance, over a lead that includes the drives' delay
        (holding it would put the reference off while the perturbation rises);
        with ``force_rate = 0`` this is :meth:`lead`.
        """
        A_L, G0, G1 = self.ramp_matrices()
        return ramp_lead(A_L, G0, G1, self.state, np.asarray(force, float), force_rate)

    _ramp: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def lead(self, force: np.ndarray) -> np.ndarray:
        """The state :attr:`lead_s` ahead of :attr:`state` with ``force`` still held.

        The zero-order hold lags the continuous admittance by half a period on
        average, and a drive may apply a setpoint a period after it was sent;
        commanding the stages that far ahead cancels both delays, which otherwise
        show up as a damping error in the rendered admittance at the
        perturbation's frequencies (docs/emulators.md, "Measured").
        """
        A_h, B_h = self.lead_matrices()
        return zoh_step(A_h, B_h, self.state, np.asarray(force, float))

    _half: tuple[np.ndarray, np.ndarray] | None = None

    def step(self, force: np.ndarray, dt: float | None = None) -> np.ndarray:
        """Advance with ``force`` = f_sensor + u_pert (N) held; returns the state.

        ``dt`` (s) defaults to the period; a late cycle passes the time that
        really elapsed, so a stall of the loop does not leave the reference
        behind the handle (the stages would then pull it back).
        """
        A_d, B_d = self.hold_matrices(dt)
        self.state = zoh_step(A_d, B_d, self.state, np.asarray(force, float))
        return self.state

    def hold_matrices(self, dt: float | None) -> tuple[np.ndarray, np.ndarray]:
        """``A_d, B_d`` of a hold of ``dt`` s (the period's, unless ``dt`` differs)."""
        if dt is None or abs(dt - self.period) < 1e-6 * self.period:
            return self.A_d, self.B_d
        return self.discretise(dt)

    def lead_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """``A_h, B_h``: the state :attr:`lead_s` ahead with the force held (:meth:`lead`)."""
        if self._half is None:
            self._half = self.discretise(self.lead_s)
        return self._half

    def ramp_matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``A_L, G0, G1``: the state :attr:`lead_s` ahead with a force ramp
        (:meth:`lead_ramp`)."""
        if self._ramp is None:
            L = self.lead_s
            aug = np.zeros((8, 8))
            aug[:4, :4] = self._A * L
            aug[:4, 4:6] = self._B * L
            aug[4:6, 6:8] = np.eye(2) * L
            E = expm(aug)
            c = np.ascontiguousarray
            self._ramp = (c(E[:4, :4]), c(E[:4, 4:6]), c(E[:4, 6:8]))
        return self._ramp


def step_response(M: float, D: float, force: float, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position and velocity of ``M xdd + D xd = F`` from rest for a force step at t = 0.

    ``xd = F/D (1 - exp(-t D/M))``, ``x = F/D (t - M/D (1 - exp(-t D/M)))``.
    """
    tau = M / D
    decay = 1.0 - np.exp(-np.asarray(t) / tau)
    return force / D * (t - tau * decay), force / D * decay


def bessel_prefilter(cutoff_hz: float, period: float) -> tuple[np.ndarray, ...]:
    """A second-order Bessel low-pass of the force, discretised for the loop.

    Bessel (normalised to its group delay ``1 / (2 pi cutoff_hz)``): its phase is
    linear far beyond the band of the experiment, so its lag is a delay that a lead
    cancels. Discretised with the bilinear transform at ``period`` (unit gain at DC).

    Returns
    -------
    A, B, C, D : arrays (2, 2), (2,), (2,), float
        ``z_k+1 = A z_k + B f_k``, ``f_lp,k = C z_k + D f_k`` per axis.
    delay_s : float
        Its group delay at DC, s (measured on the discrete filter).
    """
    b, a = signal.bessel(2, 2.0 * np.pi * cutoff_hz, analog=True, norm="delay")
    A, B, C, D, _ = signal.cont2discrete(signal.tf2ss(b, a), period, method="bilinear")
    num, den = signal.ss2tf(A, B, C, D)
    _, gd = signal.group_delay((num[0], den), w=[2.0 * np.pi * 0.1 * period])
    return A, B[:, 0], C[0], float(D[0, 0]), float(gd[0]) * period


class BandSplitLead:
    """The lead of eq 26 split into bands, so that a delayed force keeps the loop stable.

    The drives reach a setpoint a setpoint delay plus an interpolation period after
    it is sent; :meth:`AdmittanceModel.lead_ramp` commands the state that far ahead
    with the force held over the lead. For the measured force that extrapolation has a
    gain at the loop's high frequencies several times that of the admittance itself
    (the velocity a force adds within one period, times the lead), and the sensor sees
    the inertia of the handle and the arm through the stiff servo there: with a force
    sample 0.25-0.5 ms old (a filter, an async board) the loop oscillates at 250-300 Hz
    (``docs/control-loop.md``). Here the measured force's part of the command is

        s_1 + (e^{A Lam} - I) s_2 + G_Lam f_2,      Lam = lead + tau_1 + force delay,

    where ``s_1`` and ``s_2`` are eq 26 driven by the force through the Bessel
    low-passes :func:`bessel_prefilter` ``(cutoff_hz[0])`` and ``(cutoff_hz[1])``
    (``tau_1`` the first one's delay) and ``f_2`` the second one's output: below both
    cut-offs this is eq 26 led by the lead (the first filter's delay and the force
    sample's are delays, the increment ``(e^{A Lam} - I) s_2 ~ Lam xd`` cancels them
    and the lead); above them the command has less gain than the admittance alone.
    The perturbation force and the initial state keep the plain lead
    (:meth:`AdmittanceModel.lead_ramp`): they are known, not fed back. The price is
    the rendering near 5 Hz: the increment lags by the second filter's delay, so the
    rendered damping falls short there (``docs/control-loop.md``, "Delays").

    Parameters
    ----------
    model : AdmittanceModel
        Eq 26 and its lead (``model.lead_s``).
    cutoff_hz : (float, float)
        Cut-offs of the command's fast band (its delay is led away) and of the
        band that forms the lead's increment, Hz.
    force_delay_s : float
        The force sample's own delay (the sensor's ``group_delay_s``), also led away.
    """

    def __init__(
        self, model: AdmittanceModel, cutoff_hz: tuple[float, float], force_delay_s: float = 0.0
    ) -> None:
        T = model.period
        self.cutoff_hz = (float(cutoff_hz[0]), float(cutoff_hz[1]))
        self.filters = tuple(bessel_prefilter(fc, T) for fc in self.cutoff_hz)
        self.force_delay_s = float(force_delay_s)
        self.lead_s = model.lead_s + self.filters[0][4] + self.force_delay_s
        """The horizon ``Lam`` of the increment, s."""
        self.A_d, self.B_d = model.A_d, model.B_d
        E, G = model.discretise(self.lead_s)
        self.A_inc = np.ascontiguousarray(E - np.eye(4))
        self.G_lam = G
        A_L, _ = model.discretise(model.lead_s)
        self.A_L = A_L
        self.raw = np.zeros(4)
        """Eq 26 driven by the measured force alone, unfiltered ([x1, x2, xd1, xd2])."""
        self.bands = np.zeros((2, 4))
        """``s_1`` and ``s_2``."""
        self.z = np.zeros((2, 2, 2))
        """Filter states: [filter, axis, state]."""

    def reset(self, force: np.ndarray) -> None:
        """Start from rest with the filters settled at ``force`` (N, per axis)."""
        self.raw[:] = 0.0
        self.bands[:] = 0.0
        for i, (A, B, _, _, _) in enumerate(self.filters):
            # steady state z = (I - A)^-1 B f
            zs = np.linalg.solve(np.eye(2) - A, B)
            self.z[i] = np.outer(force, zs)

    def step(self, force: np.ndarray) -> np.ndarray:
        """Advance with the measured force ``force`` (N) and return its part of the
        command minus the plain lead of its unfiltered response (to be added to
        :meth:`AdmittanceModel.lead_ramp` of the whole state)."""
        out = np.empty((2, 2))
        for i, (A, B, C, D, _) in enumerate(self.filters):
            z = self.z[i]
            out[i] = z.dot(C) + D * force
            self.z[i] = z.dot(A.T) + np.outer(force, B)
        f1, f2 = out
        A_d, B_d = self.A_d, self.B_d
        self.raw = A_d.dot(self.raw) + B_d.dot(force)
        s1 = A_d.dot(self.bands[0]) + B_d.dot(f1)
        s2 = A_d.dot(self.bands[1]) + B_d.dot(f2)
        self.bands[0], self.bands[1] = s1, s2
        return s1 + self.A_inc.dot(s2) + self.G_lam.dot(f2) - self.A_L.dot(self.raw)
