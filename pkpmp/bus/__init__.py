"""Fake-hardware bus: message layout (and DBC), CiA 402-style fake drives, streamer, closed loop.

Knows nothing of learning: the closed loop takes any body schema.
"""

from pkpmp.bus.closed_loop import collect_calibration, run_pmp_on_bus, stream_result, stream_trajectory
from pkpmp.bus.drives import FAULT_KINDS, DriveParams, FakeDrives, Fault
from pkpmp.bus.layout import EncodingError, dbc_text
from pkpmp.bus.streamer import OUTCOMES, Streamer, StreamError, StreamInterrupted, StreamLog, validate_trajectory

__all__ = [
    "DriveParams",
    "EncodingError",
    "FAULT_KINDS",
    "FakeDrives",
    "Fault",
    "OUTCOMES",
    "StreamError",
    "StreamInterrupted",
    "StreamLog",
    "Streamer",
    "collect_calibration",
    "dbc_text",
    "run_pmp_on_bus",
    "stream_result",
    "stream_trajectory",
    "validate_trajectory",
]
