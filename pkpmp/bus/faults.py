"""Faults injected into the fake drives: what each kind does, on which node, from which SYNC, for how long.

Scripted by SYNC count (:class:`Fault`) or by time (:meth:`Fault.at_time`, :meth:`Fault.parse` with ``s``
suffixes); the fake drives (:mod:`pkpmp.bus.drives`) ask :meth:`Fault.active` at every SYNC.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal, cast, get_args

from pkpmp.errors import ConfigError
from pkpmp.validation import integer, number

__all__ = ["FAULT_KINDS", "Fault", "FaultKind", "fault_kind"]

FaultKind = Literal[
    "drop_setpoint",
    "drop_reply",
    "delay_reply",
    "drive_fault",
    "heartbeat_loss",
    "frozen_feedback",
    "sdo_abort",
    "reboot",
    "never_boots",
    "bus_off",
]
FAULT_KINDS = get_args(FaultKind)


def fault_kind(kind: str) -> FaultKind:
    """``kind`` as a :data:`FaultKind`.

    Raises:
        ConfigError: not one of :data:`FAULT_KINDS` (the message lists them).
    """
    if kind not in FAULT_KINDS:
        raise ConfigError(f"unknown fault {kind!r}; valid: {', '.join(FAULT_KINDS)}")
    return cast(FaultKind, kind)


@dataclass(frozen=True)
class Fault:
    """An injected fault: ``kind`` on ``node`` (1-based; 0 = every node) from SYNC ``frame`` for ``count`` SYNCs.

    Script by frame count directly, or by time with :meth:`at_time` (seconds since power-up).

    Kinds: ``drop_setpoint`` (the drive never receives the RPDO), ``drop_reply`` (no TPDO),
    ``delay_reply`` (the TPDO goes out one SYNC late), ``drive_fault`` (the drive faults with
    EMCY 0xFF01 at ``frame``), ``heartbeat_loss`` (no heartbeats), ``frozen_feedback`` (the encoder
    value stops changing), and the CANopen ones: ``sdo_abort`` (every SDO download is aborted with
    0x08000022 while active: use frame 0 to fail the start-up configuration), ``reboot`` (the node
    resets at ``frame``: boot-up message, pre-operational, its SDO configuration lost), ``never_boots``
    (the node is silent from power-up: no boot-up, no SDO answer), ``bus_off`` (the node's controller
    goes bus-off at ``frame``: it sends and receives nothing for ``count`` SYNCs).
    """

    kind: FaultKind
    node: int
    frame: int
    count: int = 1

    def __post_init__(self) -> None:
        fault_kind(self.kind)
        object.__setattr__(self, "node", integer(f"fault {self.kind}: node", self.node, lo=0, hi=127))
        object.__setattr__(self, "frame", integer(f"fault {self.kind}: frame", self.frame, lo=0, hi=2**62))
        object.__setattr__(self, "count", integer(f"fault {self.kind}: count", self.count, lo=1, hi=2**62))

    def check_nodes(self, node_ids: int | Iterable[int]) -> None:
        """Refuse a fault on a node the bus does not have (it would silently do nothing).

        Args:
            node_ids: the node ids on the bus, or their number (ids 1..n).

        Raises:
            ConfigError: ``node`` is not 0 (every node) or one of ``node_ids``.
        """
        ids = list(range(1, node_ids + 1)) if isinstance(node_ids, int) else list(node_ids)
        if self.node != 0 and self.node not in ids:
            nodes = f"1..{ids[-1]}" if ids == list(range(1, len(ids) + 1)) else ", ".join(map(str, ids))
            raise ConfigError(f"fault {self.kind} on node {self.node}: this bus has nodes {nodes} (0 = every node)")

    @classmethod
    def at_time(cls, kind: str, node: int, start: float, duration: float, period: float) -> Fault:
        """A fault scripted by time [s since power-up] and duration [s], for SYNC ``period`` [s]."""
        start = number(f"fault {kind}: start", start, lo=0.0, hi=1e9, unit="s")
        duration = number(f"fault {kind}: duration", duration, lo=0.0, hi=1e9, unit="s")
        period = number(f"fault {kind}: period", period, lo=0.0, lo_open=True, hi=1.0, unit="s")
        return cls(fault_kind(kind), node, int(round(start / period)), max(1, int(round(duration / period))))

    def active(self, node: int, frame: int) -> bool:
        return (self.node in (0, node)) and self.frame <= frame < self.frame + self.count

    @classmethod
    def parse(cls, text: str, period: float = 0.004) -> Fault:
        """``kind:node:frame[:count]`` (SYNC frames) or ``kind:node:1.2s[:0.1s]`` (seconds).

        Examples: ``drop_reply:2:100:3``, ``drive_fault:4:1.5s``.
        """
        parts = text.split(":")
        try:
            if len(parts) not in (3, 4):
                raise ValueError
            if parts[2].endswith("s"):
                dur = float(parts[3].rstrip("s")) if len(parts) == 4 else period
                return cls.at_time(parts[0], int(parts[1]), float(parts[2][:-1]), dur, period)
            return cls(fault_kind(parts[0]), int(parts[1]), int(parts[2]), int(parts[3]) if len(parts) == 4 else 1)
        except (ValueError, OverflowError) as e:
            if isinstance(e, ConfigError):
                raise
            raise ConfigError(
                f"fault {text!r}: write kind:node:frame[:count] (SYNC frames) or "
                f"kind:node:START s[:DURATION s] with kind in {', '.join(FAULT_KINDS)}"
            ) from e
