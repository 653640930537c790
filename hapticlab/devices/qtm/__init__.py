"""Qualisys motion capture: the QTM real-time protocol over TCP (no CAN on these cameras).

:class:`~hapticlab.devices.qtm.backend.QtmRtMotionCaptureBackend` is the
``qtm_rt`` motion-capture backend (client: the ``qtm-rt`` package);
:mod:`~hapticlab.devices.qtm.rt_protocol` builds the protocol's packets for the
emulated QTM server :class:`hapticlab.devices.emulators.qtm.QtmRtEmulator`.
See ``docs/devices-qualisys.md``.
"""

from hapticlab.devices.qtm.backend import FrameTransform, QtmRtMotionCaptureBackend

__all__ = ["FrameTransform", "QtmRtMotionCaptureBackend"]
