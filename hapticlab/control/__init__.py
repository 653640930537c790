"""The fixed-rate control loop and its real-time scheduling.

The sample recorder that streams the loop's data to disk is
:mod:`hapticlab.session.recorder`.

See ``docs/control-loop.md``.
"""

from .loop import ControlLoop, LoopTiming
from .realtime import (
    RealtimeStatus,
    request_realtime,
    restore_scheduling,
)

__all__ = [
    "ControlLoop",
    "LoopTiming",
    "RealtimeStatus",
    "request_realtime",
    "restore_scheduling",
]
