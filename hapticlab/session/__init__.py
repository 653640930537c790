"""Session files: in-memory model, writer, validating reader (format version 1) and the
sample recorder that streams a live run into the file.

See ``docs/data-format.md`` for the on-disk layout.
"""

from .model import (
    FORMAT_NAME,
    FORMAT_VERSION,
    Apparatus,
    ArmGeometry,
    Session,
    SessionFormatError,
    Trial,
)
from .reader import read_session, read_truth_windows
from .recorder import (
    Channel,
    HDF5StreamSink,
    MemorySink,
    RecorderError,
    SampleRecorder,
    SampleSink,
)
from .writer import SessionWriter, write_session

__all__ = [
    "Channel",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "Apparatus",
    "ArmGeometry",
    "HDF5StreamSink",
    "MemorySink",
    "RecorderError",
    "SampleRecorder",
    "SampleSink",
    "Session",
    "SessionFormatError",
    "SessionWriter",
    "Trial",
    "read_session",
    "read_truth_windows",
    "write_session",
]
