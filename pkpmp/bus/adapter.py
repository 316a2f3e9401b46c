"""The CAN adapter and the node ids of the drives on it, for the host and the fake drives alike."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import can

from pkpmp.bus import layout as L
from pkpmp.errors import ConfigError

__all__ = ["node_id_list", "open_bus"]


def open_bus(interface: str, channel: str, bitrate: float | None = None) -> can.BusABC:
    """A python-can bus, or :class:`~pkpmp.errors.ConfigError` saying why it cannot be opened.

    ``bitrate`` goes to adapters whose python-can driver sets it (PCAN, Kvaser, ...); SocketCAN's is set
    with ``ip link set can0 type can bitrate 1000000``, and the virtual bus has none."""
    if not isinstance(interface, str) or not isinstance(channel, str) or not channel:
        raise ConfigError(f"a CAN interface and channel are names; got {interface!r}, {channel!r}")
    options: dict[str, Any] = {}
    if bitrate is not None and interface not in ("virtual", "socketcan"):
        options["bitrate"] = int(bitrate)
    try:
        return can.Bus(interface=interface, channel=channel, receive_own_messages=False, **options)
    except (can.CanError, ImportError, OSError, ValueError, NotImplementedError) as e:
        first = str(e).splitlines()[0][:160] if str(e) else type(e).__name__
        raise ConfigError(
            f"cannot open the CAN bus (interface {interface!r}, channel {channel!r}): {first}; the fake drives "
            "use interface 'virtual', a real adapter e.g. 'socketcan' with channel 'can0'"
        ) from e


def node_id_list(node_ids: Iterable[int] | None, n: int) -> list[int]:
    """The node id of each of ``n`` drives: 1..n by default; distinct, in 1..127.

    Raises:
        ConfigError: not ``n`` distinct ids in 1..127.
    """
    if node_ids is None:
        return list(range(1, n + 1))
    try:
        ids = [int(i) for i in node_ids]
    except (TypeError, ValueError) as e:
        raise ConfigError(f"node ids must be integers 1..{L.MAX_NODES}, got {node_ids!r}") from e
    if len(ids) != n or len(set(ids)) != n or not all(1 <= i <= L.MAX_NODES for i in ids):
        raise ConfigError(f"give {n} distinct node ids in 1..{L.MAX_NODES} (one per actuator), got {node_ids!r}")
    return ids
