"""CAN identifiers, CiA 402 codes and position encoding of the pkpmp drive bus (CANopen, CiA 301/402).

| frame | COB-ID | bytes |
|---|---|---|
| NMT command | 0x000 | 2: command, node id |
| SYNC | 0x080 | 0 |
| EMCY, node n | 0x080 + n | 8: error code u16, error register u8, 5 manufacturer bytes |
| TPDO1, node n | 0x180 + n | as mapped (:mod:`pkpmp.bus.dictionary`): statusword, position actual |
| RPDO1, node n | 0x200 + n | as mapped: controlword, target position |
| SDO response / request, node n | 0x580 + n / 0x600 + n | 8 |
| heartbeat / boot-up, node n | 0x700 + n | 1: NMT state (0x00 boot-up, 0x05 operational, 0x7F pre-operational) |

Nodes are numbered 1..n in actuator order unless given. Positions travel as integer counts:
micrometres for prismatic actuators, micro-radians for revolute ones. Encoding refuses non-finite
values and values outside the i32 field (it never wraps or clips).
"""

from __future__ import annotations

import math

from pkpmp.errors import PkpmpError

__all__ = [
    "CSP",
    "EMCY_BASE",
    "EMCY_CODES",
    "HEARTBEAT_BASE",
    "MAX_NODES",
    "NMT",
    "NMT_ID",
    "POSITION_SCALE",
    "RPDO1_BASE",
    "SYNC_ID",
    "TPDO1_BASE",
    "Controlword",
    "EncodingError",
    "Statusword",
    "counts_to_position",
    "position_to_counts",
]

NMT_ID = 0x000
SYNC_ID = 0x080
EMCY_BASE = 0x080
TPDO1_BASE = 0x180
RPDO1_BASE = 0x200
HEARTBEAT_BASE = 0x700
MAX_NODES = 127
POSITION_SCALE = 1e6  # counts per metre (um) or per radian (urad)
I32 = (-(2**31), 2**31 - 1)


class EncodingError(PkpmpError, ValueError):
    """A value cannot be put on the bus: non-finite, or outside its field's range."""


class Controlword:
    """CiA 402 controlword commands."""

    DISABLE_VOLTAGE = 0x0000
    QUICK_STOP = 0x0002
    SHUTDOWN = 0x0006
    SWITCH_ON = 0x0007
    ENABLE_OPERATION = 0x000F
    FAULT_RESET = 0x0080


class Statusword:
    """CiA 402 statusword values of each state (bits 0-3, 5, 6) and the masks to read them."""

    SWITCH_ON_DISABLED = 0x0040
    READY_TO_SWITCH_ON = 0x0021
    SWITCHED_ON = 0x0023
    OPERATION_ENABLED = 0x0027
    QUICK_STOP_ACTIVE = 0x0007
    FAULT = 0x0008
    MASK = 0x006F


class NMT:
    """NMT states (heartbeat byte) and commands (CiA 301)."""

    BOOT_UP = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F
    START = 0x01
    STOP = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


EMCY_CODES = {
    0x0000: "no error / reset",
    0x8611: "following error",
    0x8130: "set-point watchdog (life guard) expired",
    0x8612: "target outside the position limits (software limits 0x607D or the stroke)",
    0x8400: "set-points faster than the maximum profile velocity 0x607F",
    0xFF01: "injected drive fault",
}

#: modes of operation (0x6060): cyclic synchronous position
CSP = 8


def position_to_counts(value: float, name: str = "position") -> int:
    """SI position [m or rad] -> integer counts [um or urad]; refuses non-finite and out-of-range values."""
    if not isinstance(value, (int, float)) or not math.isfinite(value):
        raise EncodingError(f"{name} = {value!r} is not finite; nothing non-finite goes on the bus")
    counts = round(value * POSITION_SCALE)
    if not I32[0] <= counts <= I32[1]:
        raise EncodingError(
            f"{name} = {value!r} is outside the i32 field "
            f"[{I32[0] / POSITION_SCALE}, {I32[1] / POSITION_SCALE}] (m or rad)"
        )
    return int(counts)


def counts_to_position(counts: int) -> float:
    return counts / POSITION_SCALE
