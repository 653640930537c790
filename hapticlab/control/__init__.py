"""The fixed-rate control loop, its real-time scheduling and the sample recorder.

See ``docs/control-loop.md``.
"""

from .loop import ControlLoop, LoopTiming
from .realtime import (
    RealtimeStatus,
    normal_scheduling_for_this_thread,
    request_realtime,
    restore_scheduling,
)
from .recorder import (
    Channel,
    HDF5StreamSink,
    MemorySink,
    RecorderError,
    SampleRecorder,
    SampleSink,
)

__all__ = [
    "Channel",
    "ControlLoop",
    "HDF5StreamSink",
    "LoopTiming",
    "MemorySink",
    "RealtimeStatus",
    "RecorderError",
    "SampleRecorder",
    "SampleSink",
    "normal_scheduling_for_this_thread",
    "request_realtime",
    "restore_scheduling",
]
