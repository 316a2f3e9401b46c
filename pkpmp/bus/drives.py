"""Fake CiA 402-style drives on a python-can bus, with scriptable faults and an optional "real" robot.

One node per actuator (node ``n`` = actuator ``n - 1``). Each drive runs the CiA 402 state
machine (switch on disabled -> ready to switch on -> switched on -> operation enabled, quick stop,
fault, fault reset), latches the last received set-point on SYNC, moves with a first-order lag
and a velocity limit, checks the stroke and the following error (against its encoder, as a real
drive does), quantises and optionally adds noise to the encoder, keeps a set-point watchdog, and
sends a reply per SYNC, EMCY on faults and a heartbeat every ``heartbeat_every`` SYNCs.

With ``real_robot`` (a description whose geometry differs from the nominal one) and
``encoder_offsets`` the machine behind the drives is not the nominal one: the drives report the
real actuator coordinates plus the encoder zero errors, and :meth:`FakeDrives.tracker_pose` is
what an external pose tracker (laser tracker) would measure: the real robot's FK at the true
actuator positions.

Two clocks: :meth:`process` handles everything pending (lockstep: the caller drives it after
each SYNC, deterministic); :meth:`start` runs the same loop in a thread (wall clock).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from typing import Literal

import can
import numpy as np

from pkpmp.bus import layout as L
from pkpmp.errors import ConfigError, PkpmpError
from pkpmp.robot.description import Robot
from pkpmp.validation import integer, number, vector

__all__ = ["DriveParams", "Fault", "FakeDrives", "FAULT_KINDS", "open_bus"]

FAULT_KINDS = ("drop_setpoint", "drop_reply", "delay_reply", "drive_fault", "heartbeat_loss", "frozen_feedback")


def open_bus(interface: str, channel: str) -> can.BusABC:
    """A python-can bus, or :class:`~pkpmp.errors.ConfigError` saying why it cannot be opened."""
    if not isinstance(interface, str) or not isinstance(channel, str) or not channel:
        raise ConfigError(f"a CAN interface and channel are names; got {interface!r}, {channel!r}")
    try:
        return can.Bus(interface=interface, channel=channel, receive_own_messages=False)
    except (can.CanError, ImportError, OSError, ValueError, NotImplementedError) as e:
        first = str(e).splitlines()[0][:160] if str(e) else type(e).__name__
        raise ConfigError(
            f"cannot open the CAN bus (interface {interface!r}, channel {channel!r}): {first}; the fake drives "
            "use interface 'virtual', a real adapter e.g. 'socketcan' with channel 'can0'"
        ) from e


@dataclass(frozen=True)
class DriveParams:
    """Drive behaviour (SI units).

    Attributes:
        period: SYNC period assumed in lockstep [s] (wall clock measures it).
        lag_time: first-order lag time constant of the position loop [s].
        max_velocity: velocity limit [m/s or rad/s].
        following_error_limit: |commanded - encoder| that trips a following-error fault [m or rad].
        encoder_resolution: quantisation step [m or rad] (1 um / 1 urad = one count on the bus).
        encoder_noise: standard deviation of encoder noise [m or rad].
        watchdog_syncs: SYNCs without a new set-point, in operation enabled, before a watchdog fault.
        heartbeat_every: SYNCs between heartbeats.
    """

    period: float = 0.004
    lag_time: float = 0.008
    max_velocity: float = 0.5
    following_error_limit: float = 0.01
    encoder_resolution: float = 1e-6
    encoder_noise: float = 0.0
    watchdog_syncs: int = 5
    heartbeat_every: int = 25

    def __post_init__(self):
        for name, hi in (
            ("period", 1.0),
            ("lag_time", 1e3),
            ("max_velocity", 1e3),
            ("following_error_limit", 1e3),
            ("encoder_resolution", 1.0),
        ):
            object.__setattr__(self, name, number(name, getattr(self, name), lo=0.0, lo_open=True, hi=hi))
        object.__setattr__(self, "encoder_noise", number("encoder_noise", self.encoder_noise, lo=0.0, hi=1.0))
        for name in ("watchdog_syncs", "heartbeat_every"):
            object.__setattr__(self, name, integer(name, getattr(self, name), lo=1, hi=1_000_000))


@dataclass(frozen=True)
class Fault:
    """An injected fault: ``kind`` on ``node`` (1-based; 0 = every node) from SYNC ``frame`` for ``count`` SYNCs.

    Script by frame count directly, or by time with :meth:`at_time` (seconds since power-up).

    Kinds: ``drop_setpoint`` (the drive never receives the set-points), ``drop_reply`` (no reply),
    ``delay_reply`` (the reply goes out one SYNC late), ``drive_fault`` (the drive faults with
    EMCY 0xFF01 at ``frame``), ``heartbeat_loss`` (no heartbeats), ``frozen_feedback`` (the encoder
    value stops changing).
    """

    kind: Literal["drop_setpoint", "drop_reply", "delay_reply", "drive_fault", "heartbeat_loss", "frozen_feedback"]
    node: int
    frame: int
    count: int = 1

    def __post_init__(self):
        if self.kind not in FAULT_KINDS:
            raise ConfigError(f"unknown fault {self.kind!r}; valid: {', '.join(FAULT_KINDS)}")
        object.__setattr__(self, "node", integer(f"fault {self.kind}: node", self.node, lo=0, hi=127))
        object.__setattr__(self, "frame", integer(f"fault {self.kind}: frame", self.frame, lo=0, hi=2**62))
        object.__setattr__(self, "count", integer(f"fault {self.kind}: count", self.count, lo=1, hi=2**62))

    def check_nodes(self, n_nodes: int) -> None:
        """Refuse a fault on a node the bus does not have (it would silently do nothing).

        Raises:
            ConfigError: ``node`` is not 0 (every node) or 1..``n_nodes``.
        """
        if self.node > n_nodes:
            raise ConfigError(
                f"fault {self.kind} on node {self.node}: this robot has nodes 1..{n_nodes} (0 = every node)"
            )

    @classmethod
    def at_time(cls, kind: str, node: int, start: float, duration: float, period: float) -> Fault:
        """A fault scripted by time [s since power-up] and duration [s], for SYNC ``period`` [s]."""
        start = number(f"fault {kind}: start", start, lo=0.0, hi=1e9, unit="s")
        duration = number(f"fault {kind}: duration", duration, lo=0.0, hi=1e9, unit="s")
        period = number(f"fault {kind}: period", period, lo=0.0, lo_open=True, hi=1.0, unit="s")
        return cls(kind, node, int(round(start / period)), max(1, int(round(duration / period))))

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
            return cls(parts[0], int(parts[1]), int(parts[2]), int(parts[3]) if len(parts) == 4 else 1)
        except (ValueError, OverflowError) as e:
            if isinstance(e, ConfigError):
                raise
            raise ConfigError(
                f"fault {text!r}: write kind:node:frame[:count] (SYNC frames) or "
                f"kind:node:START s[:DURATION s] with kind in {', '.join(FAULT_KINDS)}"
            ) from e


@dataclass
class _Node:
    index: int
    state: int = L.Statusword.SWITCH_ON_DISABLED
    position: float = 0.0  # true actuator coordinate of the machine [m or rad]
    latched: float | None = None  # latched target in reported coordinates
    sequence: int = 0
    pending: tuple[int, float, int] | None = None
    last_setpoint_sync: int = 0
    error_register: int = 0
    frozen: float | None = None
    delayed: list = field(default_factory=list)
    last_cw: int = 0


class FakeDrives:
    """The fake hardware: ``robot.n_act`` CiA 402 drives on ``can.Bus(interface, channel)``.

    Args:
        robot: nominal robot (stroke limits, actuator units).
        channel, interface: python-can bus (``virtual`` is in-process and loss-free).
        params: drive behaviour.
        faults: injected faults.
        real_robot: the machine's true geometry (default: the nominal robot).
        encoder_offsets: ``(n_act,)`` zero errors added to every reported position [m or rad].
        initial_reported: ``(n_act,)`` reported positions at power-up (default: the nominal home).
        seed: seed of the encoder noise.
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
    ):
        self.robot = robot
        self.real_robot = real_robot or robot
        if self.real_robot.n_act != robot.n_act:
            raise PkpmpError("the real robot must have as many actuators as the nominal one")
        self.params = params
        self.faults = tuple(faults)
        for f in self.faults:
            f.check_nodes(robot.n_act)
        self.offsets = (
            np.zeros(robot.n_act)
            if encoder_offsets is None
            else vector("encoder_offsets", encoder_offsets, robot.n_act, lo=-1.0, hi=1.0)
        )
        self.rng = np.random.default_rng(integer("seed", seed, lo=0))
        self.bus = open_bus(interface, channel)
        if initial_reported is None:
            initial_reported = robot.home_q_a
        self.nodes = [
            _Node(i, position=float(q - o))
            for i, (q, o) in enumerate(zip(np.asarray(initial_reported, float), self.offsets))
        ]
        self.sync_count = 0
        self._last_sync_time: float | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.lock = threading.Lock()

    # --- what the machine really does ---------------------------------------------------------
    @property
    def true_positions(self) -> np.ndarray:
        return np.array([n.position for n in self.nodes])

    def tracker_pose(self, noise: float = 0.0) -> np.ndarray:
        """The real platform pose an external tracker would measure (real-geometry FK) [m, rad]."""
        from pkpmp.kinematics.casadi_fk import solve_fk

        fk = solve_fk(self.real_robot, self.true_positions)
        if not fk.ok:
            raise PkpmpError(f"the real robot has no working-mode pose at {self.true_positions} ({fk.status})")
        return fk.pose + (self.rng.normal(0, noise, fk.pose.shape) if noise > 0 else 0.0)

    def _reported(self, node: _Node) -> float:
        p = self.params
        raw = node.position + self.offsets[node.index]
        if p.encoder_noise > 0:
            raw += self.rng.normal(0, p.encoder_noise)
        value = round(raw / p.encoder_resolution) * p.encoder_resolution
        if node.frozen is not None:
            return node.frozen
        return value

    # --- bus handling ---------------------------------------------------------------------------
    def _send(self, arbitration_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False))

    def _fault(self, node: _Node, code: int) -> None:
        if node.state != L.Statusword.FAULT:
            node.state = L.Statusword.FAULT
            node.error_register = 0x01 if code == 0xFF01 else 0x81
            self._send(L.EMCY_BASE + node.index + 1, L.encode_emcy(code, node.error_register))

    def _controlword(self, node: _Node, cw: int) -> None:
        S = L.Statusword
        rising_reset = (cw & 0x80) and not (node.last_cw & 0x80)
        node.last_cw = cw
        if node.state == S.FAULT:
            if rising_reset:
                node.state, node.error_register = S.SWITCH_ON_DISABLED, 0
                self._send(L.EMCY_BASE + node.index + 1, L.encode_emcy(0x0000, 0))
            return
        if not cw & 0x02:  # quick stop / disable voltage
            node.state = S.QUICK_STOP_ACTIVE if node.state == S.OPERATION_ENABLED else S.SWITCH_ON_DISABLED
            return
        low = cw & 0x0F
        if low == 0x06:
            node.state = S.READY_TO_SWITCH_ON
        elif low == 0x07 and node.state in (S.READY_TO_SWITCH_ON, S.SWITCHED_ON):
            node.state = S.SWITCHED_ON
        elif low == 0x0F and node.state in (S.SWITCHED_ON, S.QUICK_STOP_ACTIVE, S.OPERATION_ENABLED):
            if node.state != S.OPERATION_ENABLED:
                node.latched = None  # hold the actual position until the first set-point
                node.last_setpoint_sync = self.sync_count
            node.state = S.OPERATION_ENABLED

    def _on_setpoint(self, node: _Node, data: bytes) -> None:
        if any(f.kind == "drop_setpoint" and f.active(node.index + 1, self.sync_count) for f in self.faults):
            return
        cw, target, seq = L.decode_setpoint(data)
        self._controlword(node, cw)
        node.pending = (cw, target, seq)

    def _on_sync(self, now: float | None) -> None:
        p, S = self.params, L.Statusword
        k = self.sync_count
        dt = p.period
        if now is not None and self._last_sync_time is not None:
            dt = max(1e-6, now - self._last_sync_time)
        self._last_sync_time = now
        for node in self.nodes:
            nid = node.index + 1
            if any(f.kind == "drive_fault" and f.frame == k and f.node in (0, nid) for f in self.faults):
                self._fault(node, 0xFF01)
            if node.state == S.OPERATION_ENABLED:
                if node.pending is not None:
                    _, target, node.sequence = node.pending
                    node.latched = target
                    node.last_setpoint_sync = k
                elif k - node.last_setpoint_sync > p.watchdog_syncs:
                    self._fault(node, 0x8130)
                a = self.robot.actuators[node.index]
                if node.latched is not None and not a.lower <= node.latched <= a.upper:
                    self._fault(node, 0x8612)
            node.pending = None
            if node.state == S.OPERATION_ENABLED and node.latched is not None:
                cmd = node.latched - self.offsets[node.index]
                step = (cmd - node.position) * (1.0 - math.exp(-dt / p.lag_time))
                vmax = p.max_velocity * dt
                node.position += max(-vmax, min(vmax, step))
            frozen = any(f.kind == "frozen_feedback" and f.active(nid, k) for f in self.faults)
            if frozen and node.frozen is None:
                node.frozen = self._reported(node)
            elif not frozen:
                node.frozen = None
            reported = self._reported(node)
            if (
                node.state == S.OPERATION_ENABLED
                and node.latched is not None
                and abs(node.latched - reported) > p.following_error_limit
            ):
                self._fault(node, 0x8611)
            reply = (L.REPLY_BASE + nid, L.encode_reply(node.state, reported, node.sequence, node.error_register))
            for msg in node.delayed:
                self._send(*msg)
            node.delayed = []
            if any(f.kind == "delay_reply" and f.active(nid, k) for f in self.faults):
                node.delayed.append(reply)
            elif not any(f.kind == "drop_reply" and f.active(nid, k) for f in self.faults):
                self._send(*reply)
            if k % p.heartbeat_every == 0 and not any(
                f.kind == "heartbeat_loss" and f.active(nid, k) for f in self.faults
            ):
                self._send(L.HEARTBEAT_BASE + nid, L.encode_heartbeat(L.NMT.OPERATIONAL))
        self.sync_count += 1

    def handle(self, msg: can.Message, now: float | None = None) -> None:
        aid = msg.arbitration_id
        with self.lock:
            if aid == L.SYNC_ID:
                self._on_sync(now)
            elif L.SETPOINT_BASE < aid <= L.SETPOINT_BASE + len(self.nodes):
                self._on_setpoint(self.nodes[aid - L.SETPOINT_BASE - 1], msg.data)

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
        import time

        def loop():
            while not self._stop.is_set():
                msg = self.bus.recv(timeout=0.01)
                if msg is not None:
                    self.handle(msg, now=time.perf_counter())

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

    def __exit__(self, *exc) -> None:
        self.shutdown()
