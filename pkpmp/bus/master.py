"""The host as a CANopen master, on python-canopen: NMT start-up, SDO configuration, one synchronous period.

Start-up (:meth:`CanopenMaster.configure`), for every node, before any set-point is sent:

1. NMT *reset node*, then wait for its boot-up message (``boot_timeout``);
2. by SDO: producer heartbeat time 0x1017, modes of operation 0x6060 = 8 (cyclic synchronous
   position, after checking 0x6502 says the drive has it), interpolation time period 0x60C2
   (the host period), following error window 0x6065; RPDO1 mapped to controlword 0x6040 and target
   position 0x607A, TPDO1 to statusword 0x6041 and position actual value 0x6064, both synchronous
   (transmission type 1); every other PDO invalidated; both mappings read back by SDO and compared;
   the axis limits (:class:`AxisLimits`), where given and where the EDS has the objects: software
   position limits 0x607D sub 1/2 [counts] and maximum profile velocity 0x607F [counts/s], each read
   back and compared (a drive that stores another value is refused); an EDS without them is noted in
   :attr:`CanopenMaster.startup_notes` (the host's checks are then the only barrier). 0x6080 (maximum
   motor speed) is in motor units pkpmp does not know, and is left to the drive's commissioning;
3. NMT *start*.

An EDS that is missing or malformed, a node that does not boot, an SDO abort (its code and the
CiA 301 meaning in the message) or a mapping the drive refuses ends the start-up with a
:class:`~pkpmp.errors.ConfigError` naming the node and the object.

One period (:meth:`CanopenMaster.exchange`): every RPDO1, then a SYNC from python-canopen's SYNC
producer (``network.sync.transmit()``), then the TPDO1 of every node, collected until all have
answered or the reply timeout. The heartbeat consumer (``NmtMaster.add_heartbeat_callback``) notes
every heartbeat and any boot-up message (a node that rebooted mid-run), the EMCY consumer
(``EmcyConsumer.add_callback``) every emergency.

What is python-canopen's and what is ours: the network, SDO client, PDO maps (mapping written and
read back with ``PdoMap.save()`` / ``PdoMap.read()``), NMT master, EMCY consumer and SYNC producer
are the package's. The CiA 402 state machine is stepped here, one controlword per period in the
RPDO, using the package's statusword masks (:class:`canopen.profiles.p402.State402`):
``BaseNode402.state`` cannot drive a cyclic synchronous drive, because it writes the controlword
outside the period (it transmits the RPDO only when the PDO is not synchronous) and then waits
for statusword TPDOs in real time (``TIMEOUT_SWITCH_STATE_*``), while here TPDOs come only on the
host's SYNC. ``BaseNode402.op_mode``'s setter logs SDO errors instead of raising them, so 0x6060
is written by SDO directly. ``NmtMaster.wait_for_bootup`` forgets a boot-up that arrived before it
was called (it clears the last state first), which in lockstep is every boot-up, so boot-ups are
recorded by the heartbeat callback instead; ``SyncProducer.start`` (a timer thread) would race with
the RPDOs of the period, so the host sends each SYNC itself, right after the RPDOs.

Clocks: ``wall`` runs python-canopen's usual ``can.Notifier`` thread; ``lockstep`` has no thread:
after every frame the host sends, the fake drives handle it and the host reads their answers, so
SDO transfers, boot-ups and PDO exchanges happen in a deterministic order.
"""

from __future__ import annotations

import functools
import queue
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, TypeVar

import can
import canopen
import numpy as np
from canopen.emcy import EmcyError
from canopen.pdo import PdoMap
from canopen.profiles.p402 import State402
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from pkpmp.bus import layout as L
from pkpmp.bus.adapter import node_id_list, open_bus
from pkpmp.bus.dictionary import (
    DRIVE_EDS,
    LIMIT_OBJECTS,
    RPDO_OBJECTS,
    TPDO_OBJECTS,
    EdsSpec,
    PdoLayout,
    eds_per_node,
    find_object,
    load_eds,
    pdo_maps,
    period_frames,
)
from pkpmp.errors import ConfigError, PkpmpError

__all__ = ["AxisLimits", "CanopenMaster", "Exchange", "Reply", "StreamError", "interpolation_period", "state_name"]


class StreamError(PkpmpError):
    """The drives could not be configured, enabled or recovered."""


def state_name(statusword: int) -> str:
    """The CiA 402 state a statusword shows (python-canopen's masks), lower case."""
    for state, (mask, bits) in State402.SW_MASK.items():
        if statusword & mask == bits:
            return state.lower()
    return f"unknown 0x{statusword:04x}"


def interpolation_period(period: float) -> tuple[int, int]:
    """0x60C2 value and index (period = value x 10^index s, value in 1..255) of ``period`` [s], exactly.

    Raises:
        ConfigError: no value/index pair gives ``period`` to within 0.1 %.
    """
    for index in (-3, -4, -5, -2, -1, 0):
        value = round(period / 10.0**index)
        if 1 <= value <= 255 and abs(value * 10.0**index - period) <= 1e-3 * period:
            return value, index
    raise ConfigError(
        f"period {period:g} s cannot be written as the interpolation time period 0x60C2 (value 1..255 x 10^index s)"
    )


def _abort_text(e: SdoAbortedError) -> str:
    return f"SDO abort 0x{e.code:08X} ({SdoAbortedError.CODES.get(e.code, 'unknown abort code')})"


def _raw(variable: Any) -> Any:
    """An SDO variable's value (read from the node when called)."""
    return variable.raw


class LockstepPeer(Protocol):
    """What the master needs of the fake drives in lockstep: handle every pending frame (their count)."""

    def process(self) -> int: ...


@dataclass(frozen=True)
class AxisLimits:
    """What the start-up writes into one drive: the software position limits ``lower``, ``upper`` [m or rad]
    and the maximum profile velocity ``velocity`` [m/s or rad/s] (``inf``: the whole field, no limit)."""

    lower: float
    upper: float
    velocity: float

    def counts(self, who: str) -> tuple[int, int, int]:
        """(0x607D sub 1, 0x607D sub 2 [counts], 0x607F [counts/s])."""
        lo = L.position_to_counts(self.lower, f"{who} lower position limit")
        hi = L.position_to_counts(self.upper, f"{who} upper position limit")
        if not lo <= hi:
            raise ConfigError(f"{who}: position limits [{self.lower:g}, {self.upper:g}]: lower must be <= upper")
        if not self.velocity > 0:
            raise ConfigError(f"{who}: maximum profile velocity {self.velocity!r} must be > 0")
        v = 0xFFFFFFFF if self.velocity * L.POSITION_SCALE >= 0xFFFFFFFF else round(self.velocity * L.POSITION_SCALE)
        return lo, hi, max(1, v)


#: a logged frame: ``(seconds since the start, "tx" | "rx", COB-ID, data)``
Frame = tuple[float, str, int, bytes]
T = TypeVar("T")


class _HostNetwork(canopen.Network):
    """python-canopen's network, logging every frame; in lockstep each frame sent is handled by the fake
    drives at once and their answers read back, without threads."""

    def __init__(self, bus: can.BusABC, lockstep_drives: LockstepPeer | None, t0: float):
        super().__init__(bus)
        self.frames: list[Frame] = []
        self._drives = lockstep_drives
        self._t0 = t0

    def now(self) -> float:
        return time.perf_counter() - self._t0

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        super().send_message(can_id, data, remote)
        self.frames.append((self.now(), "tx", can_id, bytes(data)))
        if self._drives is not None:
            self._drives.process()
            self.pump()

    def notify(self, can_id: int, data: bytearray, timestamp: float) -> None:
        self.frames.append((self.now(), "rx", can_id, bytes(data)))
        super().notify(can_id, data, timestamp)

    def pump(self) -> None:
        assert self.bus is not None  # given at construction
        while (msg := self.bus.recv(timeout=0.0)) is not None:
            self.notify(msg.arbitration_id, msg.data, msg.timestamp)


@dataclass
class Reply:
    """One TPDO1: the statusword and the reported position [m or rad], ``latency`` after the SYNC [s]."""

    statusword: int
    actual: float
    latency: float


@dataclass
class Exchange:
    """What one period brought back.

    Attributes:
        replies: axis -> this period's reply (the last TPDO of the axis after the SYNC).
        late: axis -> how many replies of earlier periods arrived during this one.
        emcy: ``(axis, code, error register)`` of every emergency received.
        booted: axes whose node sent a boot-up message (it reset) since the last period.
    """

    replies: dict[int, Reply]
    late: dict[int, int] = field(default_factory=dict)
    emcy: list = field(default_factory=list)
    booted: list = field(default_factory=list)


class CanopenMaster:
    """The CANopen master of ``len(names)`` drives.

    Args:
        names: one name per axis (the joint), used in messages.
        interface: python-can interface (``virtual`` with the fake drives; ``socketcan``...).
        channel: python-can channel (``can0``...).
        clock: ``lockstep`` (``drives`` handle each frame as it is sent) or ``wall``.
        drives: the fake drives (lockstep only).
        eds: the EDS of every node, or one per node (the vendor's files on real drives).
        node_ids: node id of each axis (default 1..n).
        reply_timeout: wall clock: how long to wait for the TPDOs of one period [s].
        boot_timeout: how long to wait for the boot-up messages after the NMT reset [s].
        sdo_timeout: how long to wait for each SDO answer [s].
        heartbeat_ms: producer heartbeat time written to every node [ms].
        following_window: following error window written to every node (0x6065) [m or rad].
        bitrate: the bus bit rate [bit/s], for the bus-load check (and the adapter, see ``open_bus``).
    """

    def __init__(
        self,
        names: list[str],
        interface: str = "virtual",
        channel: str = "pkpmp",
        clock: str = "lockstep",
        drives: LockstepPeer | None = None,
        eds: EdsSpec = DRIVE_EDS,
        node_ids: Iterable[int] | None = None,
        reply_timeout: float | None = None,
        boot_timeout: float = 5.0,
        sdo_timeout: float = 0.3,
        heartbeat_ms: int = 100,
        following_window: float = 0.01,
        bitrate: float = 1e6,
    ):
        n = len(names)
        self.names, self.n, self.clock = list(names), n, clock
        self.node_ids = node_id_list(node_ids, n)
        eds_list = eds_per_node(eds, n)
        ods = [load_eds(e, nid) for e, nid in zip(eds_list, self.node_ids)]  # file errors before the bus opens
        #: data bytes of the SYNC, RPDO1 and TPDO1 of one period (for the bus-load check)
        self.period_frames = period_frames(eds_list)
        self.reply_timeout, self.boot_timeout, self.heartbeat_ms = reply_timeout, boot_timeout, heartbeat_ms
        self.following_window = following_window
        self.bitrate = bitrate
        self.bus = open_bus(interface, channel, bitrate)
        self.network = _HostNetwork(self.bus, drives if clock == "lockstep" else None, time.perf_counter())
        self.nodes: list[canopen.RemoteNode] = []
        for i, (od, nid) in enumerate(zip(ods, self.node_ids)):
            node = canopen.RemoteNode(nid, od)
            self.network.add_node(node)
            node.sdo.RESPONSE_TIMEOUT = sdo_timeout
            node.nmt.add_heartbeat_callback(functools.partial(self._on_heartbeat, i))
            node.emcy.add_callback(functools.partial(self._on_emcy, i))
            self.nodes.append(node)
        if clock == "wall":
            self.network.notifier = can.Notifier(self.bus, self.network.listeners, 0.5)
        self._replies: queue.SimpleQueue = queue.SimpleQueue()
        self._emcy: queue.SimpleQueue = queue.SimpleQueue()
        self._booted: set[int] = set()
        self.last_heartbeat = np.zeros(n, dtype=int)
        self.period_index = 0
        self.configured_period: float | None = None
        self.layouts: dict[int, PdoLayout] = {}
        self.rpdo_axis: dict[int, int] = {}  # RPDO1 COB-ID -> axis
        self.startup_time: float | None = None  # of the last start-up [s]
        #: what the last start-up could not do, in words (a drive without software position limits...)
        self.startup_notes: list[str] = []
        self.startups = 0
        self._rpdo: list = [None] * n  # (COB-ID, codec) of each axis's RPDO1
        self._tpdo_codec: list = [None] * n

    @property
    def frames(self) -> list:
        return self.network.frames

    def now(self) -> float:
        return self.network.now()

    def who(self, i: int) -> str:
        return f"node {self.node_ids[i]} ({self.names[i]})"

    # --- consumers (notifier thread in wall clock) ------------------------------------------------
    def _on_heartbeat(self, i: int, state: int) -> None:
        if state == L.NMT.BOOT_UP:
            self._booted.add(i)
        else:
            self.last_heartbeat[i] = self.period_index

    def _on_emcy(self, i: int, entry: EmcyError) -> None:
        if entry.code & 0xFF00:  # 0x00xx: error reset / no error
            self._emcy.put((i, entry.code, entry.register))

    def _on_tpdo(self, i: int, pdo_map: PdoMap) -> None:
        statusword, position = self._tpdo_codec[i].unpack_from(pdo_map.data)
        self._replies.put((i, statusword, position, self.now()))

    # --- start-up -----------------------------------------------------------------------------------
    def _sdo(self, i: int, what: str, action: Callable[[], T]) -> T:
        try:
            return action()
        except SdoAbortedError as e:
            raise ConfigError(f"{self.who(i)}: {what}: {_abort_text(e)}") from None
        except SdoCommunicationError as e:
            raise ConfigError(f"{self.who(i)}: {what}: {e} (is the node on the bus and in pre-operational?)") from None

    def configure(self, period: float, limits: Sequence[AxisLimits] | None = None) -> None:
        """NMT reset, SDO configuration and NMT start of every node for the host period ``period`` [s], with
        ``limits`` (one per axis) written into the drives where given.

        Raises:
            ConfigError: a node does not boot, aborts an SDO transfer, refuses a mapping or stores other limits
                than those written.
        """
        value, index = interpolation_period(period)
        if limits is not None and len(limits) != self.n:
            raise ConfigError(f"give the limits of every axis ({self.n}), got {len(limits)}")
        counts = [lim.counts(self.who(i)) for i, lim in enumerate(limits)] if limits is not None else None
        self.startup_notes = []
        t0 = time.perf_counter()
        self.configured_period = None  # nothing is sent as a set-point until this completes
        self._booted.clear()
        for node in self.nodes:
            node.nmt.send_command(L.NMT.RESET_NODE)
        deadline = time.perf_counter() + self.boot_timeout
        while len(self._booted) < self.n and time.perf_counter() < deadline and self.clock == "wall":
            time.sleep(0.001)
        missing = [i for i in range(self.n) if i not in self._booted]
        if missing:
            raise ConfigError(
                f"{', '.join(self.who(i) for i in missing)}: no boot-up message within {self.boot_timeout:g} s of "
                "the NMT reset: not powered, not on this bus (check the interface, channel and bitrate), or "
                f"another node id (this bus expects node ids {self.node_ids})"
            )
        for i in range(self.n):
            self._configure_node(i, value, index)
            if counts is not None:
                self._write_limits(i, counts[i])
        for node in self.nodes:
            node.nmt.send_command(L.NMT.START)
        self._booted.clear()
        while not self._replies.empty():
            self._replies.get_nowait()
        self.configured_period = period
        self.startup_time = time.perf_counter() - t0
        self.startups += 1

    def _configure_node(self, i: int, value: int, index: int) -> None:
        node, od = self.nodes[i], self.nodes[i].object_dictionary
        if 0x6502 in od:
            modes = self._sdo(i, "reading the supported drive modes 0x6502", lambda: node.sdo[0x6502].raw)
            if not modes & 0x80:
                raise ConfigError(
                    f"{self.who(i)}: the drive does not offer cyclic synchronous position "
                    f"(supported drive modes 0x6502 = 0x{modes:08X}, bit 7 clear)"
                )

        def write(what: str, obj: Any, v: int) -> None:
            self._sdo(i, f"writing {what} = {v}", lambda: setattr(obj, "raw", v))

        write("the producer heartbeat time 0x1017 [ms]", node.sdo[0x1017], self.heartbeat_ms)
        write("the mode of operation 0x6060 (8: cyclic synchronous position)", node.sdo[0x6060], L.CSP)
        write("the interpolation time period value 0x60C2 sub 1", node.sdo[0x60C2][1], value)
        write("the interpolation time index 0x60C2 sub 2", node.sdo[0x60C2][2], index)
        window = L.position_to_counts(self.following_window, "following window")
        write("the following error window 0x6065 [counts]", node.sdo[0x6065], window)
        for maps, wanted, label in ((node.rpdo, RPDO_OBJECTS, "RPDO"), (node.tpdo, TPDO_OBJECTS, "TPDO")):
            for k, m in pdo_maps(maps).items():
                cob: int = self._sdo(i, f"reading the {label}{k} COB-ID", functools.partial(_raw, m.com_record[1]))
                if k != 1:
                    if not cob & 0x80000000:
                        write(f"the {label}{k} COB-ID (invalid: unused)", m.com_record[1], cob | 0x80000000)
                    continue
                m.clear()
                for obj in wanted:
                    m.add_variable(*obj)
                m.cob_id, m.trans_type, m.enabled = cob & 0x7FF, 1, True
                names = " and ".join(f"0x{ix:04X}" for ix, _ in wanted)
                self._sdo(i, f"mapping {names} into {label}1 (synchronous)", m.save)
                self._sdo(i, f"reading back the {label}1 mapping", m.read)
                got = [(v.index, v.subindex) for v in m.map if v.length]
                if got != list(wanted) or m.trans_type != 1 or not m.enabled:
                    raise ConfigError(
                        f"{self.who(i)}: {label}1 reads back as {[f'0x{ix:04X}' for ix, _ in got]} "
                        f"(transmission type {m.trans_type}, {'valid' if m.enabled else 'invalid'}), not the "
                        f"synchronous mapping of {names} written"
                    )
                self.layouts[m.cob_id] = PdoLayout.from_pdo_map(f"{label}1_{self.node_ids[i]}", m)
        rpdo, tpdo = node.rpdo[1], node.tpdo[1]
        self.rpdo_axis[rpdo.cob_id] = i
        # The period's frames are packed and read with the mapping read back above: the same layout that
        # decodes the logs, so what goes on the bus is what the drive said it maps.
        self._rpdo[i] = (rpdo.cob_id, self.layouts[rpdo.cob_id].codec())
        self._tpdo_codec[i] = self.layouts[tpdo.cob_id].codec()
        tpdo.callbacks = [functools.partial(self._on_tpdo, i)]

    def _write_limits(self, i: int, counts: tuple[int, int, int]) -> None:
        """0x607D sub 1/2 and 0x607F by SDO, each read back; a note where the EDS has no such object."""
        node, od = self.nodes[i], self.nodes[i].object_dictionary
        missing = [
            f"0x{ix:04X}" + (f" sub {s}" if s else "") for ix, s in LIMIT_OBJECTS if find_object(od, ix, s) is None
        ]
        if missing:
            self.startup_notes.append(
                f"{self.who(i)}: its EDS has no {', '.join(missing)}: the drive does not check "
                "those limits itself (the host's checks are the only barrier)"
            )
        for (ix, sub), v in zip(LIMIT_OBJECTS, counts):
            if find_object(od, ix, sub) is None:
                continue
            obj = node.sdo[ix][sub] if sub else node.sdo[ix]
            what = f"0x{ix:04X}" + (f" sub {sub}" if sub else "") + f" ({LIMIT_OBJECTS[(ix, sub)][2]})"
            self._sdo(i, f"writing {what} = {v}", functools.partial(setattr, obj, "raw", v))
            back = self._sdo(i, f"reading back {what}", functools.partial(_raw, obj))
            if back != v:
                raise ConfigError(f"{self.who(i)}: {what} reads back as {back}, not the {v} written")

    # --- one period ----------------------------------------------------------------------------------
    def exchange(self, controlword: int, targets: np.ndarray) -> Exchange:
        """Send every axis ``controlword`` and its target [m or rad] in RPDO1, then a SYNC; collect the TPDOs.

        Raises:
            EncodingError: a target is non-finite or outside the field (nothing of the period was sent).
            StreamError: the start-up configuration has not completed.
        """
        if self.configured_period is None:
            raise StreamError("the drives are not configured (NMT and SDO start-up): no set-point is sent before")
        counts = [L.position_to_counts(float(t), f"target of {self.names[i]}") for i, t in enumerate(targets)]
        late = self.drain_late()  # replies that came after the previous period's deadline
        try:
            for i in range(self.n):
                cob_id, codec = self._rpdo[i]
                self.network.send_message(cob_id, codec.pack(controlword, counts[i]))
            t_sync = self.now()
            self.network.sync.transmit()
        except (can.CanError, OSError) as e:
            why = str(e).splitlines()[0][:120] if str(e) else type(e).__name__
            raise StreamError(
                f"the CAN adapter did not send a frame ({why}): bus-off, unplugged or its queue full"
            ) from None
        replies: dict[int, Reply] = {}
        deadline = t_sync + (self.reply_timeout or 0.0)
        while len(replies) < self.n:
            try:
                if self.clock == "lockstep":
                    i, sw, pos, t = self._replies.get_nowait()
                else:
                    i, sw, pos, t = self._replies.get(timeout=max(0.0, deadline - self.now()))
            except queue.Empty:
                break
            if i in replies:  # the first was an earlier period's late reply
                late[i] = late.get(i, 0) + 1
            replies[i] = Reply(sw, L.counts_to_position(pos), t - t_sync)
        emcy = []
        while not self._emcy.empty():
            emcy.append(self._emcy.get_nowait())
        booted = sorted(self._booted)
        self._booted.clear()
        self.period_index += 1
        return Exchange(replies, late, emcy, booted)

    def drain_late(self) -> dict[int, int]:
        """Axis -> TPDOs received since the last period's deadline (late replies)."""
        late: dict[int, int] = {}
        while True:
            try:
                i = self._replies.get_nowait()[0]
            except queue.Empty:
                return late
            late[i] = late.get(i, 0) + 1

    def shutdown(self) -> None:
        if self.network.notifier is not None:
            self.network.notifier.stop(1.0)
            self.network.notifier = None
        self.bus.shutdown()
