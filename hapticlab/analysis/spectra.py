"""Energy spectral densities of jerks and the high-pass cut-off (paper eq 24, section 2.2.1)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import fft as sfft

from hapticlab.analysis.plausibility import AnalysisWarning


@dataclass
class JerkSpectra:
    """Averaged ESDs of the jerks of unperturbed and perturbed movements.

    Attributes
    ----------
    freqs : (F,) array
        Frequencies in Hz.
    psi_up, psi_p : (F, 2) arrays
        Averaged ESDs of unperturbed and perturbed jerks,
        |integral of jerk e^{-2 pi i f t} dt|^2 in (m/s^3)^2 s^2.
    cutoff_hz : (2,) array
        Cut-off frequency per axis where psi_FB = psi_P - psi_UP first exceeds
        psi_UP below the feedback peak (or the fallback, see ``fallback``).
    fallback : (2,) bool array
        Axes where the ESD rule found no crossing and the cut-off is the
        fallback of :func:`fallback_cutoffs`.
    """

    freqs: np.ndarray
    psi_up: np.ndarray
    psi_p: np.ndarray
    cutoff_hz: np.ndarray
    fallback: np.ndarray = field(default_factory=lambda: np.zeros(2, dtype=bool))

    @property
    def psi_fb(self) -> np.ndarray:
        """ESD of the feedback behaviour, psi_FB = psi_P - psi_UP (section 2.2.1)."""
        return self.psi_p - self.psi_up


def energy_spectral_density(
    records: Sequence[np.ndarray], dt: float, n_fft: int, n_bins: int | None = None
) -> np.ndarray:
    """ESD of each record, eq 24: psi(f) = |int e^{-2 pi i f t} s(t) dt|^2.

    The integral is the zero-padded DFT times ``dt``.

    Parameters
    ----------
    records : sequence of (N_i, C) arrays
        Signals (here jerks in m/s^3), N_i <= n_fft.
    dt : float
        Sample period in s.
    n_fft : int
        Transform length; records are zero padded to it.
    n_bins : int, optional
        Keep only the first ``n_bins`` frequencies.

    Returns
    -------
    (R, n_bins or n_fft//2 + 1, C) array
    """
    batch = np.zeros((len(records), n_fft, records[0].shape[1]))
    for i, r in enumerate(records):
        batch[i, : r.shape[0]] = r
    spectrum = sfft.rfft(batch, axis=1)[:, :n_bins] * dt
    return spectrum.real**2 + spectrum.imag**2


MOVEMENT_FRACTION = 0.1
"""Fallback cut-off: where the unperturbed jerk ESD (both axes) falls below this fraction of
its peak, above the peak."""


class NoCrossingError(ValueError):
    """The ESD rule of section 2.2.1 finds no frequency where psi_FB exceeds psi_UP."""


def movement_cutoff(freqs: np.ndarray, psi_up: np.ndarray, fraction: float = MOVEMENT_FRACTION):
    """Fallback cut-off from the movement's spectrum: above the voluntary movement's band.

    The lowest frequency above the peak of the unperturbed jerk ESD (summed
    over both axes, DC excluded) where it has fallen below ``fraction`` of
    that peak: the voluntary movement's jerk lies below it.

    Parameters
    ----------
    freqs : (F,) array, Hz
    psi_up : (F, 2) array
        Averaged unperturbed jerk ESDs.
    """
    y = np.asarray(psi_up).sum(axis=1)
    k = int(np.argmax(y[1:])) + 1
    below = np.flatnonzero(y[k:] < fraction * y[k])
    return float(freqs[k + below[0]] if below.size else freqs[-1])


def fallback_cutoffs(
    freqs: np.ndarray, psi_up: np.ndarray, cutoffs: list[float | None]
) -> np.ndarray:
    """Per-axis cut-offs where the ESD rule failed on some axes (``None`` entries).

    An axis without a crossing takes the other axis' ESD cut-off when that
    one has a crossing (the two differ by a few tenths of a hertz in the
    paper); when neither has, both take :func:`movement_cutoff`.
    """
    good = [c for c in cutoffs if c is not None]
    fill = good[0] if len(good) == 1 else movement_cutoff(freqs, psi_up)
    return np.array([fill if c is None else c for c in cutoffs], dtype=float)


def feedback_cutoff(freqs: np.ndarray, psi_up: np.ndarray, psi_fb: np.ndarray) -> float:
    """Cut-off frequency where psi_FB becomes larger than psi_UP (section 2.2.1).

    Averaged ESDs are noisy, so "becomes larger" is read as: the lowest
    frequency from which psi_FB stays above psi_UP all the way up to the
    peak of psi_FB. The crossing is interpolated linearly in log-ratio.

    Parameters
    ----------
    freqs : (F,) array, Hz
    psi_up, psi_fb : (F,) arrays
        One axis of the averaged ESDs.
    """
    peak = int(np.argmax(psi_fb))
    above = psi_fb[: peak + 1] > psi_up[: peak + 1]
    if not above[peak]:
        raise NoCrossingError("feedback ESD never exceeds the unperturbed ESD")
    above[0] = False  # the DC bin carries no information for jerks (both ESDs ~ 0 there)
    below_idx = np.nonzero(~above)[0]
    if below_idx[-1] == 0:
        # psi_FB exceeds psi_UP at every frequency above DC (e.g. an axis without
        # movement and little noise): the lowest resolved frequency
        return float(freqs[1])
    i = int(below_idx[-1])  # last bin where psi_FB <= psi_UP; i + 1 is above
    tiny = np.finfo(float).tiny
    r0 = np.log(max(psi_fb[i], tiny) / max(psi_up[i], tiny))
    r1 = np.log(max(psi_fb[i + 1], tiny) / max(psi_up[i + 1], tiny))
    w = 0.0 if r1 == r0 else float(np.clip(-r0 / (r1 - r0), 0.0, 1.0))
    return float(freqs[i] + w * (freqs[i + 1] - freqs[i]))


def jerk_spectra(
    jerks_up: Sequence[np.ndarray],
    jerks_p: Sequence[np.ndarray],
    dt: float,
    pad_factor: int = 2,
    max_freq_hz: float = 100.0,
) -> JerkSpectra:
    """Average ESDs of unperturbed and perturbed jerks and per-axis cut-offs.

    Parameters
    ----------
    jerks_up, jerks_p : sequences of (N_i, 2) arrays
        Jerks (m/s^3) of whole unperturbed and perturbed records.
    dt : float
        Sample period in s.
    pad_factor : int
        Zero padding to ``pad_factor`` times the longest record, which samples
        the ESD finely enough (about 0.14 Hz for 3.5 s records); the crossing
        is interpolated between bins.
    max_freq_hz : float
        Highest frequency kept in Hz (the cut-offs lie near 2 Hz).
    """
    n_max = max(r.shape[0] for r in (*jerks_up, *jerks_p))
    n_fft = sfft.next_fast_len(pad_factor * n_max, real=True)
    freqs = sfft.rfftfreq(n_fft, dt)
    freqs = freqs[freqs <= max_freq_hz]
    psi_up = energy_spectral_density(jerks_up, dt, n_fft, freqs.size).mean(axis=0)
    psi_p = energy_spectral_density(jerks_p, dt, n_fft, freqs.size).mean(axis=0)
    psi_fb = psi_p - psi_up
    found: list[float | None] = []
    for a in range(2):
        try:
            found.append(feedback_cutoff(freqs, psi_up[:, a], psi_fb[:, a]))
        except NoCrossingError:
            found.append(None)
    cutoff = fallback_cutoffs(freqs, psi_up, found)
    fallback = np.array([c is None for c in found])
    return JerkSpectra(freqs, psi_up, psi_p, cutoff, fallback)


def cutoff_warnings(spectra: JerkSpectra | None, what: str = "jerks") -> list[AnalysisWarning]:
    """The warnings of a spectra's fallback cut-offs (empty without fallback)."""
    if spectra is None or not spectra.fallback.any():
        return []
    axes = [a for a in range(2) if spectra.fallback[a]]
    other = len(axes) == 1
    rule = (
        f"the other axis' ESD cut-off, {spectra.cutoff_hz[1 - axes[0]]:.2f} Hz"
        if other
        else f"{spectra.cutoff_hz[0]:.2f} Hz, where the unperturbed jerk ESD has fallen to "
        f"{MOVEMENT_FRACTION:g} of its peak (above the movement's band)"
    )
    names = " and ".join(f"x{a + 1}" for a in axes)
    return [
        AnalysisWarning(
            "cutoff_fallback",
            f"the ESD rule found no crossing on {names} (the feedback ESD of the {what} never "
            f"exceeds the unperturbed ESD below its peak); cut-off fallback: {rule}. "
            "Look at esd.png of --report, or fix the cut-offs with --cutoff",
        )
    ]
