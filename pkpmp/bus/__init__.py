"""Fake-hardware bus over CANopen: object dictionary (EDS, DBC), CiA 402 fake drives (CANopen
slaves), the host's CANopen master and streamer, bus load, closed loop.

Knows nothing of learning: the closed loop takes any body schema.
"""

from pkpmp.bus.closed_loop import collect_calibration, run_pmp_on_bus, stream_result, stream_trajectory
from pkpmp.bus.dictionary import DRIVE_EDS, dbc_text, load_eds
from pkpmp.bus.drives import DriveParams, FakeDrives
from pkpmp.bus.faults import FAULT_KINDS, Fault
from pkpmp.bus.layout import EncodingError
from pkpmp.bus.master import CanopenMaster
from pkpmp.bus.streamer import OUTCOMES, Streamer, StreamError, StreamInterrupted, StreamLog, validate_trajectory

__all__ = [
    "CanopenMaster",
    "DRIVE_EDS",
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
    "load_eds",
    "run_pmp_on_bus",
    "stream_result",
    "stream_trajectory",
    "validate_trajectory",
]
