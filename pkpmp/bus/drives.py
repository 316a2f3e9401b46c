"""Fake CiA 402 servo drives: CANopen slaves on a python-can bus, with scriptable faults and an
optional "real" robot behind them.

One node per actuator (node ids 1..n in actuator order unless given), each described by an EDS
(the shipped generic servo, :data:`~pkpmp.bus.dictionary.DRIVE_EDS`, or one per node) and built on
python-canopen's :class:`canopen.LocalNode`, which gives each drive its object dictionary and an
SDO server. On top of it each drive is an NMT slave (boot-up message at power-up and on reset;
PDOs only in operational; heartbeat producer every 0x1017 ms, counted in SYNCs so lockstep runs
are deterministic), checks every SDO write the way a drive does (PDO mappings only while the PDO
is invalid and in pre-operational, objects that cannot be mapped, more than 64 bits, modes other
than cyclic synchronous position, non-synchronous transmission types: each refused with its
CiA 301 abort code), and at every SYNC applies the RPDO (mapping read from its own dictionary),
runs the CiA 402 state machine, moves (first-order lag, velocity limit; interpolation period
0x60C2), checks every target against the stroke and the software position limits 0x607D (EMCY
0x8612) and every set-point step against the maximum profile velocity 0x607F (EMCY 0x8400), checks
the set-point watchdog and the following error window 0x6065 against its encoder (quantised,
optionally noisy), answers with its TPDO and sends EMCY on faults. The limit objects are the host's
to write at start-up (:class:`~pkpmp.bus.master.CanopenMaster`): a barrier independent of the
host's own checks.

With ``real_robot`` (a description whose geometry differs from the nominal one) and
``encoder_offsets`` the machine behind the drives is not the nominal one: the drives report the
real actuator coordinates plus the encoder zero errors, and :meth:`FakeDrives.tracker_pose` is
what an external pose tracker (laser tracker) would measure: the real robot's FK at the true
actuator positions.

Two clocks: :meth:`FakeDrives.process` handles every pending frame (lockstep: the host calls it
after each frame it sends; deterministic); :meth:`FakeDrives.start` runs the same dispatch in a
thread (wall clock).

Facts relied on (python-canopen 2.4.1 source, ``canopen/node/local.py``, ``nmt.py``, ``pdo/base.py``):
``LocalNode.set_data`` runs the write callbacks before storing, and an ``SdoAbortedError`` raised
there goes back to the client as an SDO abort with its code; ``LocalNode`` registers its
``NmtSlave`` for 0x1017 writes, which starts a timer thread (``send_periodic``) for heartbeats, and
its NMT handler never sends a boot-up on reset, so the drives replace both (their network's
``send_periodic`` sends nothing, and they unsubscribe the NMT handler); ``PdoMap.read()`` on a local node
reads the mapping from the node's own dictionary.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any, Protocol

import can
import canopen
import numpy as np
from canopen.objectdictionary import ODVariable
from canopen.sdo import SdoAbortedError

from pkpmp.bus import layout as L
from pkpmp.bus.adapter import node_id_list, open_bus
from pkpmp.bus.cia402 import FAULT_RESET, transition
from pkpmp.bus.dictionary import DRIVE_EDS, EdsSpec, eds_per_node, find_object, load_eds, pdo_maps
from pkpmp.bus.faults import FAULT_KINDS, Fault, FaultKind
from pkpmp.errors import PkpmpError
from pkpmp.robot.description import Robot
from pkpmp.validation import integer, number, vector

__all__ = ["DriveParams", "Fault", "FakeDriveError", "FakeDrives", "FAULT_KINDS"]

# SDO abort codes (CiA 301) the fake drives answer with
ABORT_NOT_IN_OD = 0x06020000
ABORT_NOT_MAPPABLE = 0x06040041
ABORT_PDO_TOO_LONG = 0x06040042
ABORT_INCOMPATIBLE = 0x06040043
ABORT_VALUE_RANGE = 0x06090030
ABORT_DEVICE_STATE = 0x08000022


@dataclass(frozen=True)
class DriveParams:
    """Drive behaviour (SI units). The period, the heartbeat time and the following error window are
    objects of the drive's dictionary (0x60C2, 0x1017, 0x6065) that the host writes by SDO.

    Attributes:
        lag_time: first-order lag time constant of the position loop [s].
        max_velocity: velocity limit [m/s or rad/s].
        encoder_resolution: quantisation step [m or rad] (1 um / 1 urad = one count on the bus).
        encoder_noise: standard deviation of encoder noise [m or rad].
        watchdog_syncs: SYNCs without a new RPDO, in operation enabled, before a watchdog fault.
    """

    lag_time: float = 0.008
    max_velocity: float = 0.5
    encoder_resolution: float = 1e-6
    encoder_noise: float = 0.0
    watchdog_syncs: int = 5

    def __post_init__(self) -> None:
        for name, hi in (("lag_time", 1e3), ("max_velocity", 1e3), ("encoder_resolution", 1.0)):
            object.__setattr__(self, name, number(name, getattr(self, name), lo=0.0, lo_open=True, hi=hi))
        object.__setattr__(self, "encoder_noise", number("encoder_noise", self.encoder_noise, lo=0.0, hi=1.0))
        object.__setattr__(self, "watchdog_syncs", integer("watchdog_syncs", self.watchdog_syncs, lo=1, hi=1_000_000))


class Plant(Protocol):
    """What the fake drives need of a physics plant (:class:`~pkpmp.sim.plant.MujocoPlant`)."""

    held: np.ndarray

    def positions(self) -> np.ndarray: ...

    def command(self, axis: int, q_a: float) -> None: ...

    def hold(self, axis: int) -> None: ...

    def ctrl(self, axis: int) -> float: ...

    def advance(self, duration: float) -> None: ...

    def settle_at(self, q_a: np.ndarray) -> bool: ...

    def tracker_pose(self) -> np.ndarray: ...


class FakeDriveError(PkpmpError):
    """The fake drives cannot run as their EDS describes them."""


class _NoPeriodicTask:
    """What the drives' network answers a periodic send with: nothing is sent (see :class:`_DriveNetwork`)."""

    def stop(self) -> None:
        pass

    def update(self, data: bytes) -> None:
        pass


class _DriveNetwork(canopen.Network):
    """The drives' side of the bus: frames are dispatched by :meth:`FakeDrives.handle` (no notifier
    thread of its own), a silent node (``never_boots``, ``bus_off``) sends nothing, and nothing is sent
    periodically: python-canopen's ``NmtSlave`` starts a heartbeat timer thread (``send_periodic``) when
    0x1017 is written, while the fake drives send their heartbeats counted in SYNCs, so that lockstep runs
    stay deterministic."""

    def __init__(self, bus: can.BusABC, silent: Callable[[int], bool]):
        super().__init__(bus)
        self._silent = silent

    def send_message(self, can_id: int, data: bytes | list[int], remote: bool = False) -> None:
        if can_id >= 0x80 and self._silent(can_id & 0x7F):
            return
        super().send_message(can_id, bytes(data), remote)

    def send_periodic(  # type: ignore[override]  # returns a task that sends nothing
        self, can_id: int, data: bytes, period: float, remote: bool = False
    ) -> _NoPeriodicTask:
        return _NoPeriodicTask()


@dataclass
class _Drive:
    """What one drive keeps beyond its object dictionary."""

    index: int
    node_id: int
    local: canopen.LocalNode
    nmt: int = L.NMT.BOOT_UP
    state: int = L.Statusword.SWITCH_ON_DISABLED
    position: float = 0.0  # true actuator coordinate of the machine [m or rad]
    latched: float | None = None  # latched target in reported coordinates
    previous: float | None = None  # the target latched one period earlier (the set-point velocity check)
    last_setpoint_sync: int = 0
    error_register: int = 0
    frozen: float | None = None
    delayed: list[tuple[int, bytes]] = field(default_factory=list)
    last_cw: int = 0
    settings: tuple | None = None  # (period, heartbeat every n SYNCs, following window, mode, limits): _settings
    objects: dict = field(default_factory=dict)  # (index, subindex) -> its ODVariable or None, looked up once


class FakeDrives:
    """The fake hardware: ``robot.n_act`` CiA 402 drives (CANopen slaves) on ``can.Bus(interface, channel)``.

    Args:
        robot: nominal robot (stroke limits, actuator units).
        channel: python-can channel.
        interface: python-can interface (``virtual`` is in-process and loss-free).
        params: drive behaviour.
        faults: injected faults.
        real_robot: the machine's true geometry (default: the nominal robot).
        encoder_offsets: ``(n_act,)`` zero errors added to every reported position [m or rad].
        initial_reported: ``(n_act,)`` reported positions at power-up (default: the nominal home).
        seed: seed of the encoder noise.
        eds: the EDS of every drive, or one per drive (default: the shipped generic servo).
        node_ids: the node id of each actuator's drive (default 1..n).
        plant: the physics behind the drives (:class:`~pkpmp.sim.plant.MujocoPlant`): the machine's motion, its
            positions and the tracker come from it; ``real_robot`` is then the plant's own robot.
    """

    def __init__(
        self,
        robot: Robot,
        channel: str = "pkpmp",
        interface: str = "virtual",
        params: DriveParams = DriveParams(),
        faults: tuple[Fault, ...] | list[Fault] = (),
        real_robot: Robot | None = None,
        encoder_offsets: np.ndarray | None = None,
        initial_reported: np.ndarray | None = None,
        seed: int = 0,
        eds: EdsSpec = DRIVE_EDS,
        node_ids: Iterable[int] | None = None,
        plant: Plant | None = None,
    ):
        self.robot = robot
        self.plant = plant
        self.real_robot = real_robot or robot
        if self.real_robot.n_act != robot.n_act:
            raise PkpmpError("the real robot must have as many actuators as the nominal one")
        self.params = params
        n = robot.n_act
        self.node_ids = node_id_list(node_ids, n)
        self.faults = tuple(faults)
        for f in self.faults:
            f.check_nodes(self.node_ids)
        self.offsets = (
            np.zeros(n) if encoder_offsets is None else vector("encoder_offsets", encoder_offsets, n, lo=-1.0, hi=1.0)
        )
        self.rng = np.random.default_rng(integer("seed", seed, lo=0))
        ods = [load_eds(e, nid) for e, nid in zip(eds_per_node(eds, n), self.node_ids)]
        self.sync_count = 0
        self._now: float | None = None
        self._last_sync_time: float | None = None
        self.bus = open_bus(interface, channel)
        self.network = _DriveNetwork(self.bus, self._silent_id)
        if initial_reported is None:
            initial_reported = robot.home_q_a
        machine = np.asarray(initial_reported, dtype=float) - self.offsets
        if plant is not None and np.abs(machine - plant.positions()).max() > 1e-9:
            plant.settle_at(machine)  # the machine where the drives say it is
        self.nodes: list[_Drive] = []
        for i, (od, nid, q) in enumerate(zip(ods, self.node_ids, np.asarray(initial_reported, float))):
            local = canopen.LocalNode(nid, od)
            self.network.add_node(local)
            self.network.unsubscribe(0, local.nmt.on_command)  # never sends a boot-up; see the module doc
            drive = _Drive(i, nid, local, position=float(q - self.offsets[i]))
            local.add_write_callback(lambda drive=drive, **kw: self._on_write(drive, **kw))
            self.nodes.append(drive)
        self._by_id = {d.node_id: d for d in self.nodes}
        self.network.subscribe(L.NMT_ID, self._on_nmt)
        self.network.subscribe(L.SYNC_ID, self._on_sync)
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.failure: str | None = None  # wall clock: why the drives' thread stopped
        self.lock = threading.Lock()
        for d in self.nodes:  # power-up
            self._boot(d)

    # --- what the machine really does ---------------------------------------------------------
    @property
    def true_positions(self) -> np.ndarray:
        """The machine's actuator coordinates [m or rad] (the plant's simulated joints where there is one)."""
        if self.plant is not None:
            return self.plant.positions()
        return np.array([n.position for n in self.nodes])

    def tracker_pose(self, noise: float = 0.0) -> np.ndarray:
        """The real platform pose an external tracker would measure (real-geometry FK, or the plant's output
        site) [m, rad]."""
        if self.plant is not None:
            pose = self.plant.tracker_pose()
            return pose + (self.rng.normal(0, noise, pose.shape) if noise > 0 else 0.0)
        from pkpmp.kinematics.casadi_fk import solve_fk

        fk = solve_fk(self.real_robot, self.true_positions)
        if not fk.ok:
            raise PkpmpError(f"the real robot has no working-mode pose at {self.true_positions} ({fk.status})")
        return fk.pose + (self.rng.normal(0, noise, fk.pose.shape) if noise > 0 else 0.0)

    def _reported(self, d: _Drive) -> float:
        p = self.params
        if d.frozen is not None:
            return d.frozen
        position = d.position if self.plant is None else float(self.plant.positions()[d.index])
        raw = position + self.offsets[d.index]
        if p.encoder_noise > 0:
            raw += self.rng.normal(0, p.encoder_noise)
        return round(raw / p.encoder_resolution) * p.encoder_resolution

    # --- faults -----------------------------------------------------------------------------------
    def _active(self, kind: str, d: _Drive, frame: int | None = None) -> bool:
        k = self.sync_count if frame is None else frame
        return any(f.kind == kind and f.active(d.node_id, k) for f in self.faults)

    def _silent(self, d: _Drive) -> bool:
        return any(
            (f.kind == "never_boots" and f.node in (0, d.node_id))
            or (f.kind == "bus_off" and f.active(d.node_id, self.sync_count))
            for f in self.faults
        )

    def _silent_id(self, node_id: int) -> bool:
        d = self._by_id.get(node_id)
        return d is not None and self._silent(d)

    # --- the object dictionary --------------------------------------------------------------------
    def _get(self, d: _Drive, index: int, subindex: int = 0) -> Any:
        """A value of the drive's dictionary (``SdoAbortedError`` if it has no such object or no value)."""
        obj = find_object(d.local.object_dictionary, index, subindex)
        if obj is None:
            raise SdoAbortedError(ABORT_NOT_IN_OD)
        return obj.decode_raw(d.local.get_data(index, subindex))

    def _put(self, d: _Drive, index: int, value: int, subindex: int = 0) -> None:
        """Store a live value (statusword, position...) without the SDO write checks; a drive whose EDS
        lacks the object (an optional one such as 0x603F) just does not have it."""
        key = (index, subindex)
        if key not in d.objects:
            d.objects[key] = find_object(d.local.object_dictionary, index, subindex)
        obj = d.objects[key]
        if obj is not None:
            d.local.data_store.setdefault(index, {})[subindex] = obj.encode_raw(value)

    def period(self, d: _Drive) -> float:
        """The interpolation period the host configured (0x60C2: value x 10^index) [s]."""
        return self._get(d, 0x60C2, 1) * 10.0 ** self._get(d, 0x60C2, 2)

    def _settings(self, d: _Drive) -> tuple:
        """(period [s], heartbeat every n SYNCs or 0, following window [m or rad], mode of operation, (lowest
        target, highest target [m or rad], maximum profile velocity [m/s or rad/s])), read from the dictionary
        after each SDO write (not at every SYNC). The position window is the stroke of the nominal robot (the
        machine's end stops) narrowed by the software position limits 0x607D; the velocity is 0x607F. An EDS
        without those objects leaves the stroke and the drive's own velocity limit."""
        if d.settings is None:
            period, heartbeat_ms = self.period(d), self._get(d, 0x1017)
            every = max(1, round(heartbeat_ms / 1000 / period)) if heartbeat_ms else 0
            a = self.robot.actuators[d.index]
            lo, hi, vmax = a.lower, a.upper, math.inf
            od = d.local.object_dictionary
            if find_object(od, 0x607D, 1) is not None and find_object(od, 0x607D, 2) is not None:
                lo = max(lo, L.counts_to_position(self._get(d, 0x607D, 1)))
                hi = min(hi, L.counts_to_position(self._get(d, 0x607D, 2)))
            if find_object(od, 0x607F) is not None:
                vmax = L.counts_to_position(self._get(d, 0x607F))
            window = L.counts_to_position(self._get(d, 0x6065))
            d.settings = (period, every, window, self._get(d, 0x6060), (lo, hi, vmax))
        return d.settings

    def _check_mapping_entry(self, d: _Drive, value: int, receive: bool) -> int:
        """Bits of one mapping entry (index << 16 | subindex << 8 | bits), or the SDO abort a drive gives."""
        if value == 0:
            return 0
        index, sub, bits = value >> 16, (value >> 8) & 0xFF, value & 0xFF
        obj = find_object(d.local.object_dictionary, index, sub)
        if obj is None:
            raise SdoAbortedError(ABORT_NOT_IN_OD)
        if not obj.pdo_mappable or not (obj.writable if receive else obj.readable):
            raise SdoAbortedError(ABORT_NOT_MAPPABLE)
        if bits != len(obj):
            raise SdoAbortedError(ABORT_INCOMPATIBLE)
        return bits

    def _on_write(self, d: _Drive, index: int, subindex: int, od: ODVariable, data: bytes) -> None:
        """An SDO download: refuse what a CiA 301/402 drive refuses (the abort code goes to the host)."""
        if self._active("sdo_abort", d):
            raise SdoAbortedError(ABORT_DEVICE_STATE)
        d.settings = None  # read again at the next SYNC
        raw = od.decode_raw(data)
        value = raw if isinstance(raw, int) else 0  # the objects checked below are all integers
        if 0x1400 <= index < 0x1C00:  # PDO communication and mapping parameters
            if d.nmt == L.NMT.OPERATIONAL:
                raise SdoAbortedError(ABORT_DEVICE_STATE)
            is_map = 0x1600 <= index < 0x1800 or 0x1A00 <= index < 0x1C00
            receive = index < 0x1800
            if is_map:
                if not self._get(d, index - 0x200, 1) & 0x80000000:  # the PDO must be invalid while it changes
                    raise SdoAbortedError(ABORT_DEVICE_STATE)
                if subindex == 0:
                    bits = sum(
                        self._check_mapping_entry(d, self._get(d, index, k), receive) for k in range(1, value + 1)
                    )
                    if bits > 64:
                        raise SdoAbortedError(ABORT_PDO_TOO_LONG)
                elif self._get(d, index, 0) != 0:
                    raise SdoAbortedError(ABORT_DEVICE_STATE)
                else:
                    self._check_mapping_entry(d, value, receive)
            elif subindex == 2 and not 1 <= value <= 240:  # this drive exchanges PDOs on SYNC only
                raise SdoAbortedError(ABORT_VALUE_RANGE)
        elif index == 0x6060 and value != L.CSP:
            raise SdoAbortedError(ABORT_VALUE_RANGE)
        elif index == 0x60C2 and ((subindex == 1 and value < 1) or (subindex == 2 and not -6 <= value <= 0)):
            raise SdoAbortedError(ABORT_VALUE_RANGE)

    # --- NMT --------------------------------------------------------------------------------------
    def _boot(self, d: _Drive) -> None:
        """Power-up or reset: the dictionary back to the EDS values, switch on disabled, boot-up message."""
        for m in pdo_maps(d.local.rpdo).values():
            if m.cob_id in self.network.subscribers and m.on_message in self.network.subscribers[m.cob_id]:
                self.network.unsubscribe(m.cob_id, m.on_message)
            m.enabled = False
        for m in pdo_maps(d.local.tpdo).values():
            m.enabled = False
        d.local.data_store, d.settings = {}, None
        d.state, d.latched, d.error_register, d.delayed = L.Statusword.SWITCH_ON_DISABLED, None, 0, []
        d.nmt = L.NMT.PRE_OPERATIONAL
        self.network.send_message(L.HEARTBEAT_BASE + d.node_id, [L.NMT.BOOT_UP])

    def _on_nmt(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) < 2:
            return
        command, target = data[0], data[1]
        for d in self.nodes:
            if target not in (0, d.node_id) or self._silent(d):
                continue
            if command in (L.NMT.RESET_NODE, L.NMT.RESET_COMMUNICATION):
                self._boot(d)
            elif command == L.NMT.START and d.nmt != L.NMT.OPERATIONAL:
                d.nmt = L.NMT.OPERATIONAL
                for maps in (d.local.rpdo, d.local.tpdo):
                    for m in pdo_maps(maps).values():
                        try:
                            m.read()  # the mapping the host wrote, from this drive's own dictionary
                        except SdoAbortedError:  # a PDO whose parameters have no value: it does not exist
                            m.enabled = False
                        m.is_received = False
            elif command == L.NMT.STOP:
                d.nmt = L.NMT.STOPPED
            elif command == L.NMT.ENTER_PRE_OPERATIONAL:
                d.nmt = L.NMT.PRE_OPERATIONAL

    # --- CiA 402 ----------------------------------------------------------------------------------
    def _fault(self, d: _Drive, code: int) -> None:
        if d.state != L.Statusword.FAULT:
            d.state = L.Statusword.FAULT
            d.error_register = 0x01 if code == 0xFF01 else 0x81
            self._put(d, 0x603F, code)
            d.local.emcy.send(code, d.error_register)

    def _controlword(self, d: _Drive, cw: int) -> None:
        """The CiA 402 state machine's transition on a controlword (:mod:`pkpmp.bus.cia402`)."""
        state, number = transition(d.state, cw, d.last_cw)
        d.last_cw = cw
        if number == FAULT_RESET[1]:
            d.error_register = 0
            self._put(d, 0x603F, 0)
            d.local.emcy.reset()
        elif state == L.Statusword.OPERATION_ENABLED and d.state != state:  # 4, 16: hold until the first set-point
            d.latched = None
            d.last_setpoint_sync = self.sync_count
        d.state = state

    def _apply_rpdo(self, d: _Drive) -> bool:
        """Copy the objects of every RPDO received since the last SYNC into the dictionary."""
        got = False
        for m in pdo_maps(d.local.rpdo).values():
            if m.enabled and m.is_received:
                for var in m.map:
                    if var.length:
                        d.local.data_store.setdefault(var.index, {})[var.subindex] = bytes(var.get_data())
                m.is_received, got = False, True
        return got

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        """One SYNC: every drive that is not silent takes its set-point, moves and answers; with a plant, every
        drive takes its set-point, the plant steps through the period, then every drive answers."""
        k = self.sync_count
        awake = [d for d in self.nodes if not self._silent(d)]
        if self.plant is None:
            for d in awake:
                self._sync_command(d, k)
                self._sync_report(d, k)
        else:
            for d in self.nodes:  # a silent drive's axis holds (a drive off the bus does not move its motor)
                if d in awake:
                    self._sync_command(d, k)
                else:
                    self.plant.hold(d.index)
            self.plant.advance(self._settings(awake[0])[0] if awake else self._period_guess())
            for d in awake:
                self._sync_report(d, k)
        self._last_sync_time = self._now
        self.sync_count += 1

    def _period_guess(self) -> float:
        return 0.004 if self._now is None or self._last_sync_time is None else self._now - self._last_sync_time

    def _sync_command(self, d: _Drive, k: int) -> None:
        """The first half of a drive's period: scheduled faults, the RPDO and the state machine, the checks on the
        set-point (position and velocity limits), the motion (or, with a plant, the servo's set-point)."""
        if self._scheduled("reboot", d, k):
            self._boot(d)
        period, heartbeat_every, window, mode, (lo, hi, vmax) = self._settings(d)
        dt = period
        if self._now is not None and self._last_sync_time is not None:
            dt = max(1e-6, self._now - self._last_sync_time)
        if self._scheduled("drive_fault", d, k):
            self._fault(d, 0xFF01)
        operational = d.nmt == L.NMT.OPERATIONAL
        self._take_setpoint(d, k, operational)
        target = d.latched if d.state == L.Statusword.OPERATION_ENABLED else None
        if target is not None and not lo <= target <= hi:
            self._fault(d, 0x8612)
        # Set-points one period apart may differ by the maximum profile velocity times the period, plus two
        # counts of quantisation: the drive's own barrier against a host that streams too fast.
        elif target is not None and d.previous is not None and abs(target - d.previous) > vmax * period + 2e-6:
            self._fault(d, 0x8400)
        if target is not None and d.state == L.Statusword.OPERATION_ENABLED and mode == L.CSP:
            self._move(d, target - self.offsets[d.index], dt, vmax)
        elif self.plant is not None:
            self.plant.hold(d.index)
        d.previous = d.latched if d.state == L.Statusword.OPERATION_ENABLED else None

    def _sync_report(self, d: _Drive, k: int) -> None:
        """The second half: the encoder, the following error check, the TPDO and the heartbeat."""
        period, heartbeat_every, window, mode, _ = self._settings(d)
        operational = d.nmt == L.NMT.OPERATIONAL
        reported = self._encoder(d, k)
        if d.state == L.Statusword.OPERATION_ENABLED and d.latched is not None and abs(d.latched - reported) > window:
            self._fault(d, 0x8611)
        self._put(d, 0x6041, d.state)
        self._put(d, 0x6064, L.position_to_counts(reported))
        self._put(d, 0x6061, mode)
        self._put(d, 0x1001, d.error_register)
        if operational:
            self._send_tpdos(d, k)
        if heartbeat_every and k % heartbeat_every == 0 and not self._active("heartbeat_loss", d, k):
            self.network.send_message(L.HEARTBEAT_BASE + d.node_id, [d.nmt])

    def _scheduled(self, kind: FaultKind, d: _Drive, k: int) -> bool:
        """A one-shot fault of ``kind`` for drive ``d`` at SYNC ``k``."""
        return any(f.kind == kind and f.frame == k and f.node in (0, d.node_id) for f in self.faults)

    def _take_setpoint(self, d: _Drive, k: int, operational: bool) -> None:
        """The RPDO received since the last SYNC: its controlword to the state machine, its target latched in
        operation enabled; without one, the set-point watchdog (0x8130 after ``watchdog_syncs``)."""
        if operational and self._apply_rpdo(d):
            self._controlword(d, self._get(d, 0x6040))
            if d.state == L.Statusword.OPERATION_ENABLED:
                d.latched = L.counts_to_position(self._get(d, 0x607A))
                d.last_setpoint_sync = k
        elif d.state == L.Statusword.OPERATION_ENABLED and k - d.last_setpoint_sync > self.params.watchdog_syncs:
            self._fault(d, 0x8130)

    def _move(self, d: _Drive, command: float, dt: float, max_profile_velocity: float) -> None:
        """The position loop over one period: a first-order lag towards ``command`` [m or rad, the machine's
        coordinate], limited to the drive's maximum velocity and the host's maximum profile velocity 0x607F.
        With a plant: the servo's set-point moves towards ``command`` at most that velocity times the period, and
        the plant's physics moves the machine."""
        p = self.params
        vmax = min(p.max_velocity, max_profile_velocity) * dt
        if self.plant is not None:
            now = self.plant.ctrl(d.index) if not self.plant.held[d.index] else self.plant.positions()[d.index]
            self.plant.command(d.index, now + max(-vmax, min(vmax, command - now)))
            return
        step = (command - d.position) * (1.0 - math.exp(-dt / p.lag_time))
        d.position += max(-vmax, min(vmax, step))

    def _encoder(self, d: _Drive, k: int) -> float:
        """What the encoder reports this period (frozen while a ``frozen_feedback`` fault is active)."""
        frozen = self._active("frozen_feedback", d, k)
        if frozen and d.frozen is None:
            d.frozen = self._reported(d)
        elif not frozen:
            d.frozen = None
        return self._reported(d)

    def _send_tpdos(self, d: _Drive, k: int) -> None:
        frames: list[tuple[int, bytes]] = []
        for m in pdo_maps(d.local.tpdo).values():
            if m.enabled and m.cob_id and m.trans_type and 1 <= m.trans_type <= 240 and k % m.trans_type == 0:
                mapped = [var for var in m.map if var.length]
                if all((var.offset or 0) % 8 == 0 and var.length == len(var.od) for var in mapped):  # whole objects
                    data = b"".join(d.local.get_data(var.index, var.subindex) for var in mapped)
                else:
                    for var in mapped:
                        var.set_data(d.local.get_data(var.index, var.subindex))
                    data = bytes(m.data)
                frames.append((m.cob_id, data))
        for frame in d.delayed:
            self.network.send_message(*frame)
        d.delayed = []
        if self._active("delay_reply", d, k):
            d.delayed = frames
        elif not self._active("drop_reply", d, k):
            for frame in frames:
                self.network.send_message(*frame)

    # --- bus handling -------------------------------------------------------------------------------
    def handle(self, msg: can.Message, now: float | None = None) -> None:
        """Dispatch one frame to the drives (``now``: wall-clock time, or ``None`` in lockstep).

        Raises:
            FakeDriveError: the fake drive could not handle the frame (its EDS lacks a value it needs).
        """
        try:
            self._handle(msg, now)
        except SdoAbortedError as e:  # outside an SDO transfer: the drive model read an object without a value
            raise FakeDriveError(
                f"the fake drives could not handle frame 0x{msg.arbitration_id:03X} ({type(e).__name__}: {e}); "
                "their EDS lacks an object or a default value the drive model reads"
            ) from e

    def _handle(self, msg: can.Message, now: float | None) -> None:
        aid = msg.arbitration_id
        with self.lock:
            if aid not in (L.NMT_ID, L.SYNC_ID):
                d = self._by_id.get(aid & 0x7F)
                if d is None or self._silent(d):
                    return
                if self._active("drop_setpoint", d) and any(
                    m.enabled and m.cob_id == aid for m in pdo_maps(d.local.rpdo).values()
                ):
                    return
            self._now = now
            self.network.notify(aid, msg.data, msg.timestamp)

    def process(self) -> int:
        """Handle every pending frame (lockstep clock); returns how many were handled."""
        n = 0
        while (msg := self.bus.recv(timeout=0.0)) is not None:
            self.handle(msg)
            n += 1
        return n

    # --- wall clock -----------------------------------------------------------------------------
    def start(self) -> None:
        """Run the drives in a background thread (wall-clock mode)."""

        def loop() -> None:
            while not self._stop.is_set():
                msg = self.bus.recv(timeout=0.01)
                if msg is not None:
                    try:
                        self.handle(msg, now=time.perf_counter())
                    except FakeDriveError as e:  # the drives go silent; the host's watchdogs stop it
                        self.failure = str(e)
                        return

        self._stop.clear()
        self._thread = threading.Thread(target=loop, name="pkpmp-fake-drives", daemon=True)
        self._thread.start()

    def shutdown(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
        self.bus.shutdown()

    def __enter__(self) -> FakeDrives:
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown()
