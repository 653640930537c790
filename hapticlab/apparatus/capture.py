"""The samples of one trial, copied as the control loop produces them.

The protocol runner needs a trial's time, position, measured force and perturbation
force right after the trial, before the session file's writer has caught up with
the stream. :class:`TrialCapture` copies them into buffers sized for the trial; the
manipulandum fills it in its cycle, the loop process's proxy from the samples it
receives (``hapticlab.apparatus.loop_process``).
"""

from __future__ import annotations

import numpy as np


class TrialCapture:
    """``t``, ``x``, ``f_sensor`` and ``u_pert`` of the samples since :meth:`begin`.

    Samples past the size given to :meth:`begin` are not copied (:attr:`full`).
    """

    def __init__(self) -> None:
        self._buffers: dict[str, np.ndarray] | None = None
        self._size = 0
        self.count = 0
        """Samples captured since :meth:`begin` (the index of the next one)."""

    def begin(self, max_samples: int) -> None:
        """Start copying into fresh buffers of ``max_samples`` samples."""
        self._buffers = {
            "t": np.zeros(max_samples),
            "x": np.zeros((max_samples, 2)),
            "f_sensor": np.zeros((max_samples, 2)),
            "u_pert": np.zeros((max_samples, 2)),
        }
        self._size = max_samples
        self.count = 0

    def end(self) -> dict[str, np.ndarray]:
        """The captured samples (views trimmed to :attr:`count`); the capture stops."""
        if self._buffers is None:
            raise RuntimeError("no capture in progress")
        n = self.count
        out = {k: v[:n] for k, v in self._buffers.items()}
        self._buffers = None
        return out

    @property
    def full(self) -> bool:
        """A capture is in progress and its buffers are full."""
        return self._buffers is not None and self.count >= self._size

    def append(self, t: float, x: np.ndarray, f_sensor: np.ndarray, u_pert: np.ndarray) -> None:
        """Copy one sample, if a capture is in progress and has room."""
        buffers = self._buffers
        if buffers is not None and self.count < self._size:
            i = self.count
            buffers["t"][i] = t
            buffers["x"][i] = x
            buffers["f_sensor"][i] = f_sensor
            buffers["u_pert"][i] = u_pert
            self.count = i + 1


class CapturesTrials:
    """The capture methods of a manipulandum (the in-process one and the loop process's
    proxy), over the :class:`TrialCapture` in ``self._capture``."""

    _capture: TrialCapture

    def capture_begin(self, max_samples: int) -> None:
        """Start copying t, x, f_sensor, u_pert of the following cycles into fresh buffers."""
        self._capture.begin(max_samples)

    def capture_end(self) -> dict[str, np.ndarray]:
        """The captured samples since :meth:`capture_begin` (views trimmed to the count)."""
        return self._capture.end()

    @property
    def capture_count(self) -> int:
        """Samples captured since :meth:`capture_begin` (the index of the next one)."""
        return self._capture.count

    @property
    def capture_full(self) -> bool:
        """The capture's buffers are full."""
        return self._capture.full
