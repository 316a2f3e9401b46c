"""CAN message layout of the pkpmp drive bus, in one place (CANopen / CiA 402 style).

| frame | CAN id | bytes | fields (little endian) |
|---|---|---|---|
| SYNC | 0x080 | 1 | counter u8 |
| set-point, node n | 0x200 + n | 7 | controlword u16, target i32 [um or urad], sequence u8 |
| reply, node n | 0x180 + n | 8 | statusword u16, actual i32 [um or urad], sequence echo u8, error register u8 |
| EMCY, node n | 0x080 + n | 8 | error code u16, error register u8, 5 bytes zero |
| heartbeat, node n | 0x700 + n | 1 | NMT state u8 (0x05 operational, 0x7F pre-operational, 0x04 stopped) |

Nodes are numbered 1..n in actuator order. Positions travel as integers: micrometres for
prismatic actuators, micro-radians for revolute ones. Encoding refuses non-finite values and
values outside the field's range (it never wraps or clips). :func:`dbc_text` writes the same
layout as a DBC file (shipped as ``pkpmp/bus/pkpmp.dbc``) for cantools or any CAN tool.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from pkpmp.errors import PkpmpError

__all__ = [
    "EncodingError",
    "SYNC_ID",
    "SETPOINT_BASE",
    "REPLY_BASE",
    "EMCY_BASE",
    "HEARTBEAT_BASE",
    "Controlword",
    "Statusword",
    "NMT",
    "EMCY_CODES",
    "POSITION_SCALE",
    "encode_sync",
    "encode_setpoint",
    "decode_setpoint",
    "encode_reply",
    "decode_reply",
    "encode_emcy",
    "decode_emcy",
    "encode_heartbeat",
    "position_to_counts",
    "counts_to_position",
    "dbc_text",
    "MAX_NODES",
]

SYNC_ID = 0x080
SETPOINT_BASE = 0x200
REPLY_BASE = 0x180
EMCY_BASE = 0x080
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

    NAMES = {
        0x0040: "switch on disabled",
        0x0021: "ready to switch on",
        0x0023: "switched on",
        0x0027: "operation enabled",
        0x0007: "quick stop active",
        0x0008: "fault",
    }

    @classmethod
    def name(cls, word: int) -> str:
        return cls.NAMES.get(word & cls.MASK, f"unknown 0x{word:04x}")


class NMT:
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F
    STOPPED = 0x04


EMCY_CODES = {
    0x0000: "no error / reset",
    0x8611: "following error",
    0x8130: "set-point watchdog (life guard) expired",
    0x8612: "target outside the stroke",
    0xFF01: "injected drive fault",
}


def _u(value: int, bits: int, name: str) -> int:
    if not isinstance(value, int) or not 0 <= value < 2**bits:
        raise EncodingError(f"{name} = {value!r} does not fit an unsigned {bits}-bit field [0, {2**bits - 1}]")
    return value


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


def encode_sync(counter: int) -> bytes:
    return struct.pack("<B", _u(counter, 8, "SYNC counter"))


def encode_setpoint(controlword: int, target: float, sequence: int) -> bytes:
    """7 bytes: controlword u16, target i32 [counts], sequence u8."""
    return struct.pack(
        "<HiB", _u(controlword, 16, "controlword"), position_to_counts(target, "target"), _u(sequence, 8, "sequence")
    )


def decode_setpoint(data: bytes) -> tuple[int, float, int]:
    cw, counts, seq = struct.unpack("<HiB", bytes(data[:7]))
    return cw, counts_to_position(counts), seq


def encode_reply(statusword: int, actual: float, sequence: int, error_register: int) -> bytes:
    """8 bytes: statusword u16, actual i32 [counts], sequence echo u8, error register u8."""
    return struct.pack(
        "<HiBB",
        _u(statusword, 16, "statusword"),
        position_to_counts(actual, "actual"),
        _u(sequence, 8, "sequence"),
        _u(error_register, 8, "error register"),
    )


def decode_reply(data: bytes) -> tuple[int, float, int, int]:
    sw, counts, seq, err = struct.unpack("<HiBB", bytes(data[:8]))
    return sw, counts_to_position(counts), seq, err


def encode_emcy(code: int, error_register: int) -> bytes:
    return struct.pack("<HB5x", _u(code, 16, "EMCY code"), _u(error_register, 8, "error register"))


def decode_emcy(data: bytes) -> tuple[int, int]:
    code, reg = struct.unpack("<HB", bytes(data[:3]))
    return code, reg


def encode_heartbeat(state: int) -> bytes:
    return struct.pack("<B", _u(state, 8, "NMT state"))


@dataclass(frozen=True)
class _Signal:
    name: str
    start: int
    length: int
    signed: bool
    scale: float = 1.0
    unit: str = ""


def _dbc_message(frame_id: int, name: str, dlc: int, node: str, signals: list[_Signal]) -> list[str]:
    out = [f"BO_ {frame_id} {name}: {dlc} {node}"]
    for s in signals:
        sign = "-" if s.signed else "+"
        lo = -(2 ** (s.length - 1)) * s.scale if s.signed else 0
        hi = (2 ** (s.length - 1) - 1) * s.scale if s.signed else (2**s.length - 1) * s.scale
        out.append(
            f' SG_ {s.name} : {s.start}|{s.length}@1{sign} ({s.scale:g},0) [{lo:g}|{hi:g}] "{s.unit}" Vector__XXX'
        )
    return out + [""]


def dbc_text(n_nodes: int = 6, unit: str = "um") -> str:
    """The layout as DBC text for ``n_nodes`` drives (positions in ``unit``: ``um`` or ``urad``)."""
    if not 1 <= n_nodes <= MAX_NODES:
        raise EncodingError(f"n_nodes must be in [1, {MAX_NODES}], got {n_nodes}")
    lines = [
        'VERSION ""',
        "",
        "NS_ :",
        "",
        "BS_:",
        "",
        "BU_: HOST " + " ".join(f"DRIVE{n}" for n in range(1, n_nodes + 1)),
        "",
    ]
    lines += _dbc_message(SYNC_ID, "SYNC", 1, "HOST", [_Signal("SyncCounter", 0, 8, False)])
    for n in range(1, n_nodes + 1):
        lines += _dbc_message(
            SETPOINT_BASE + n,
            f"SETPOINT_{n}",
            7,
            "HOST",
            [
                _Signal(f"Controlword_{n}", 0, 16, False),
                _Signal(f"Target_{n}", 16, 32, True, 1, unit),
                _Signal(f"Sequence_{n}", 48, 8, False),
            ],
        )
        lines += _dbc_message(
            REPLY_BASE + n,
            f"REPLY_{n}",
            8,
            f"DRIVE{n}",
            [
                _Signal(f"Statusword_{n}", 0, 16, False),
                _Signal(f"Actual_{n}", 16, 32, True, 1, unit),
                _Signal(f"SequenceEcho_{n}", 48, 8, False),
                _Signal(f"ErrorRegister_{n}", 56, 8, False),
            ],
        )
        lines += _dbc_message(
            EMCY_BASE + n,
            f"EMCY_{n}",
            8,
            f"DRIVE{n}",
            [_Signal(f"EmcyCode_{n}", 0, 16, False), _Signal(f"EmcyRegister_{n}", 16, 8, False)],
        )
        lines += _dbc_message(
            HEARTBEAT_BASE + n, f"HEARTBEAT_{n}", 1, f"DRIVE{n}", [_Signal(f"NmtState_{n}", 0, 8, False)]
        )
    return "\n".join(lines) + "\n"
