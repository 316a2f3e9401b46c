"""Stream actuator set-points to CiA 402 drives over CANopen and account for every one of them.

:class:`Streamer` is the host: a :class:`~pkpmp.bus.master.CanopenMaster` (NMT and SDO start-up,
synchronous PDOs) plus what a motion host checks every period (:meth:`Streamer.cycle`, the one
period the streamer and the closed loop share): a reply from every axis (watchdog), the statusword,
emergencies, heartbeats, boot-up messages (a node that rebooted), and the distance between what a
drive reports and its set-point. On any of them it quick-stops every axis. It can reset faults and
re-enable at the actual position without a jump (re-configuring a node that rebooted), and refuses
a trajectory that is non-finite, leaves the stroke or is faster than the drives allow -- before
sending anything.

Clocks: ``lockstep`` (the caller's :class:`~pkpmp.bus.drives.FakeDrives` handle each frame as it is
sent; deterministic, for tests) and ``wall`` (real periods; drives answer from their own thread
or a real adapter).

Every set-point ends in exactly one of :data:`OUTCOMES`. CiA 402 frames carry no sequence number,
so a reply is matched to the SYNC it follows: the last TPDO of an axis after a SYNC answers that
period, and an earlier one in the same period (or one after the period's deadline) answers the
latest earlier set-point still unanswered (*late*). :class:`StreamLog` holds the outcomes per step
and axis, the drive states over time, the events, every frame sent and received, and the PDO
mappings read back from the drives (to decode the frames).
"""

from __future__ import annotations

import contextlib
import gc
import signal
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np

from pkpmp.bus import layout as L
from pkpmp.bus.approach import approach_path
from pkpmp.bus.dictionary import DRIVE_EDS, EdsSpec, PdoLayout, decode_pdo
from pkpmp.bus.drives import FakeDrives
from pkpmp.bus.master import AxisLimits, CanopenMaster, Exchange, StreamError, state_name
from pkpmp.bus.timing import check_bus_load
from pkpmp.errors import ConfigError, LimitError
from pkpmp.kinematics.limits import check_stroke
from pkpmp.kinematics.safety import path_violation
from pkpmp.outputs import atomic_write
from pkpmp.robot.description import Robot
from pkpmp.validation import integer, number

__all__ = [
    "OUTCOMES",
    "Cycle",
    "StreamLog",
    "Streamer",
    "StreamError",
    "StreamInterrupted",
    "account",
    "validate_trajectory",
]

#: per set-point outcome codes
OUTCOMES = {0: "acked", 1: "late", 2: "lost", 3: "not sent"}
ACKED, LATE, LOST, NOT_SENT = 0, 1, 2, 3


class StreamInterrupted(KeyboardInterrupt):
    """Ctrl-C (SIGINT) or SIGTERM arrived during a stream: every enabled axis was sent a quick stop,
    and :attr:`log` holds every frame sent and received so far with its accounting. A
    ``KeyboardInterrupt``, so a script that does not catch it still stops."""

    def __init__(self, log: StreamLog):
        super().__init__("stream interrupted: every axis quick-stopped")
        self.log = log


#: ``on_reply(k, actual (n,))`` after each period of a stream: may return the next set-point row
OnReply = Callable[[int, np.ndarray], "np.ndarray | None"]


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """Let a quick stop finish: SIGINT/SIGTERM arriving meanwhile are noted, not raised (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {}
    try:
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, lambda *_: None)
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


@dataclass
class StreamLog:
    """What happened on the bus.

    Attributes:
        time: ``(steps,)`` scheduled send time of each step [s from start].
        commanded: ``(steps, n)`` set-points [m or rad].
        actual: ``(steps, n)`` reported positions (NaN where no reply came) [m or rad].
        statusword: ``(steps, n)`` statusword of each reply (-1 where none).
        outcome: ``(steps, n)`` codes of :data:`OUTCOMES`.
        events: ``(step, text)`` in order.
        frames: ``(time [s], direction 'tx'/'rx', can id, data bytes)``.
        latency: SYNC -> reply delays [s] (wall clock only).
        send_jitter: actual minus scheduled send time per step [s] (wall clock only).
        stopped_at: step of the quick stop, or ``None``.
        interrupted: the stream was stopped by Ctrl-C / SIGTERM.
        pdo_layouts: COB-ID -> PDO mapping as read back from the drives by SDO.
        startup_time: how long the CANopen start-up took when this stream ran it [s], else ``None``.
        approach_steps: how many of the first steps are the approach to the trajectory's first set-point (0: none).
        plant_pose: with a physics plant behind the drives, the output pose its tracker measured at the end.
    """

    time: np.ndarray
    commanded: np.ndarray
    actual: np.ndarray
    statusword: np.ndarray
    outcome: np.ndarray
    events: list = field(default_factory=list)
    frames: list = field(default_factory=list)
    latency: list = field(default_factory=list)
    send_jitter: list = field(default_factory=list)
    stopped_at: int | None = None
    interrupted: bool = False
    pdo_layouts: dict = field(default_factory=dict)
    startup_time: float | None = None
    approach_steps: int = 0
    plant_pose: np.ndarray | None = None

    def with_approach(self, path: np.ndarray, dt: float) -> StreamLog:
        """This log with the approach ``path`` ``(steps, n)`` before its steps (times shifted by its length)."""
        k, n = path.shape
        return StreamLog(
            np.arange(k + len(self.time)) * dt,
            np.concatenate([path, self.commanded]),
            np.full((k + len(self.time), n), np.nan),
            np.full((k + len(self.time), n), -1),
            np.full((k + len(self.time), n), NOT_SENT),
            events=list(self.events),
            startup_time=self.startup_time,
            approach_steps=k,
        )

    def counts(self) -> dict[str, int]:
        c = {name: int((self.outcome == code).sum()) for code, name in OUTCOMES.items()}
        c["total"] = int(self.outcome.size)
        c["sent"] = c["total"] - c["not sent"]
        return c

    def summary(self) -> str:
        c = self.counts()
        lines = []
        if self.startup_time is not None:
            lines.append(
                f"bus: CANopen start-up of {self.outcome.shape[1]} nodes (NMT reset and boot-up, SDO configuration, "
                f"PDO mapping read back, NMT start): {self.startup_time * 1e3:.1f} ms"
            )
        if self.approach_steps:
            lines.append(
                f"bus: approach: {self.approach_steps} steps ({self.time[self.approach_steps]:.3f} s) from the drives' "
                "positions to the trajectory's first set-point (a PMP motion under the robot's limits)"
            )
        lines += [
            f"bus: {c['total']} set-points ({self.outcome.shape[0]} steps x {self.outcome.shape[1]} axes): "
            f"sent {c['sent']}, acked {c['acked']}, late {c['late']}, lost {c['lost']}, not sent {c['not sent']}"
        ]
        if self.latency:
            lat = np.array(self.latency) * 1e3
            lines.append(
                f"bus: SYNC->reply latency p50 {np.percentile(lat, 50):.3f} ms, p99 {np.percentile(lat, 99):.3f} ms"
            )
        if self.send_jitter:
            jit = np.abs(np.array(self.send_jitter)) * 1e3
            lines.append(f"bus: loop jitter p99 {np.percentile(jit, 99):.3f} ms")
        for step, text in self.events[:12]:
            lines.append(f"bus: step {step}: {text}")
        if len(self.events) > 12:
            lines.append(f"bus: ... {len(self.events) - 12} more events")
        return "\n".join(lines)

    def decoded_pdos(self) -> dict[int, list[tuple[float, str, dict]]]:
        """Every PDO frame of the log decoded by the mappings read back from the drives:
        COB-ID -> [(time, direction, {(index, subindex): value})]."""
        out: dict[int, list] = {}
        for t, direction, aid, data in self.frames:
            layout: PdoLayout | None = self.pdo_layouts.get(aid)
            if layout is not None:
                out.setdefault(aid, []).append((t, direction, decode_pdo(layout, data)))
        return out

    def write_candump(self, path: str | Path, force: bool = False) -> None:
        """Write every frame in candump log format (``(t) can0 ID#DATA``), readable by python-can and
        cantools; atomically (a complete log or none).

        Raises:
            OutputError: ``path`` exists and pkpmp did not write it (without ``force``), or cannot be written.
        """
        with atomic_write(path, "w", force=force) as f:
            for t, _, aid, data in self.frames:
                f.write(f"({t:.6f}) can0 {aid:03X}#{bytes(data).hex().upper()}\n")


def validate_trajectory(robot: Robot, q: np.ndarray, dt: float, max_velocity: float) -> None:
    """Refuse a set-point trajectory ``(steps, n_act)`` before anything is sent.

    Raises:
        LimitError: wrong shape, non-finite values, out of stroke, or faster than ``max_velocity``.
    """
    try:
        q = np.asarray(q, dtype=float)
    except (TypeError, ValueError) as e:
        raise LimitError(f"trajectory must be numbers (steps, {robot.n_act})") from e
    if q.ndim != 2 or q.shape[1] != robot.n_act or len(q) < 1:
        raise LimitError(f"trajectory must be (steps, {robot.n_act}), got {q.shape}")
    dt = number("period dt", dt, lo=0.0, lo_open=True, hi=1.0, unit="s")
    check_stroke(robot, q)
    if len(q) > 1:
        v = np.abs(np.diff(q, axis=0)) / dt
        k, i = np.unravel_index(np.argmax(v), v.shape)
        if v[k, i] > max_velocity:
            raise LimitError(
                f"trajectory too fast: {robot.actuators[i].joint} moves at {v[k, i]:.4g} "
                f"{robot.actuators[i].unit}/s between steps {k} and {k + 1}; the drives allow "
                f"{max_velocity:g} {robot.actuators[i].unit}/s"
            )


#: the host period a streamer configures when nothing else says [s]
DEFAULT_PERIOD = 0.004


@dataclass
class Cycle:
    """One host period of motion as the streamer checked it.

    Attributes:
        actual: ``(n,)`` reported positions (NaN where no reply came) [m or rad].
        statusword: ``(n,)`` statuswords (-1 where no reply came).
        late: axis -> replies of earlier periods that arrived in this one.
        latency: SYNC -> reply delays of this period [s].
        events: what happened, in words.
        stop_reason: why every axis must stop now, or ``None``.
    """

    actual: np.ndarray
    statusword: np.ndarray
    late: dict
    latency: list
    events: list
    stop_reason: str | None


def account(log: StreamLog, k: int, cycle: Cycle) -> None:
    """Record period ``k`` in ``log``: replies acknowledge step ``k``; a late reply acknowledges the latest
    earlier step of its axis still unanswered."""
    log.actual[k], log.statusword[k] = cycle.actual, cycle.statusword
    log.outcome[k] = np.where(np.isfinite(cycle.actual), ACKED, LOST)
    account_late(log, k, cycle.late)
    log.latency.extend(cycle.latency)
    log.events.extend((k, text) for text in cycle.events)


class Streamer:
    """Host side of the drive bus: a CANopen master with the checks of a motion host.

    Args:
        robot: the robot (number of axes, strokes).
        channel: python-can channel; real drives: ``channel="can0"``.
        interface: python-can interface; real drives: ``interface="socketcan"``.
        clock: ``"lockstep"`` (needs ``drives``) or ``"wall"``.
        drives: the fake drives that handle each frame in lockstep.
        max_velocity: velocity limit used to refuse trajectories [m/s or rad/s].
        reply_watchdog: consecutive periods without a reply from an axis before a quick stop.
        heartbeat_timeout: time without a heartbeat from a node before a quick stop [s] (the drives are
            told to send one every 100 ms; the default allows for two missing).
        reply_timeout: wall clock: how long to wait for the replies of one period [s].
        following_limit: host-side check: |set-point - reported| beyond this stops the stream
            [m or rad] (a second line of defence behind the drives' own following error window;
            it catches frozen feedback from a drive that does not fault).
        eds: the EDS of every drive, or one per drive (real drives: the vendor's files).
        node_ids: node id of each actuator's drive (default 1..n).
        boot_timeout: how long the start-up waits for the boot-up messages [s].
        drive_following_window: following error window written to every drive (0x6065) [m or rad].
        bitrate: the bus bit rate [bit/s]: a real interface refuses a rate over 80 % of it.
        check_limits: refuse a trajectory that breaks one of the robot's limits (passive joints, collisions,
            singularities, drive velocity and acceleration; :func:`~pkpmp.kinematics.safety.path_violation`)
            before the first set-point; off only for a robot whose limits are checked elsewhere.

    The start-up writes every drive's own limits (:attr:`axis_limits`): the strokes as software position
    limits 0x607D, and the smaller of ``max_velocity`` and the robot's drive velocity limit as maximum profile
    velocity 0x607F, so that a drive refuses what the host should never have sent.
    """

    def __init__(
        self,
        robot: Robot,
        channel: str = "pkpmp",
        interface: str = "virtual",
        clock: str = "lockstep",
        drives: FakeDrives | None = None,
        max_velocity: float = 0.5,
        reply_watchdog: int = 3,
        heartbeat_timeout: float = 0.3,
        reply_timeout: float | None = None,
        following_limit: float = 0.005,
        eds: EdsSpec = DRIVE_EDS,
        node_ids: Iterable[int] | None = None,
        boot_timeout: float = 5.0,
        drive_following_window: float = 0.01,
        bitrate: float = 1e6,
        check_limits: bool = True,
    ):
        if clock not in ("lockstep", "wall"):
            raise ConfigError(f"clock must be 'lockstep' or 'wall', got {clock!r}")
        if clock == "wall" and reply_timeout is None:
            raise ConfigError("the wall clock needs reply_timeout (e.g. 0.8 * period)")
        if clock == "lockstep" and drives is None:
            raise ConfigError("the lockstep clock needs the drives object to process after each SYNC")
        self.robot, self.clock = robot, clock
        self.check_limits = bool(check_limits)
        self.n = robot.n_act
        self.max_velocity = number("max_velocity", max_velocity, lo=0.0, lo_open=True, hi=1e3)
        self.reply_watchdog = integer("reply_watchdog", reply_watchdog, lo=1, hi=1_000_000)
        self.heartbeat_timeout = number("heartbeat_timeout", heartbeat_timeout, lo=0.0, lo_open=True, hi=1e4, unit="s")
        if reply_timeout is not None:
            reply_timeout = number("reply_timeout", reply_timeout, lo=0.0, lo_open=True, hi=10.0)
        self.following_limit = number("following_limit", following_limit, lo=0.0, lo_open=True, hi=1e3)
        boot_timeout = number("boot_timeout", boot_timeout, lo=0.0, lo_open=True, hi=600.0, unit="s")
        window = number("drive_following_window", drive_following_window, lo=0.0, lo_open=True, hi=1e3)
        bitrate = number("bitrate", bitrate, lo=1e4, hi=1e6, unit="bit/s")  # classical CAN: 10 kbit/s .. 1 Mbit/s
        self.interface = interface
        self.master = CanopenMaster(
            [a.joint for a in robot.actuators],
            interface=interface,
            channel=channel,
            clock=clock,
            drives=drives,
            eds=eds,
            node_ids=node_ids,
            reply_timeout=reply_timeout,
            boot_timeout=boot_timeout,
            following_window=window,
            bitrate=bitrate,
        )
        #: what the start-up writes into each drive
        self.axis_limits = [
            AxisLimits(float(lo), float(hi), min(self.max_velocity, dl.velocity))
            for lo, hi, dl in zip(robot.stroke_lower, robot.stroke_upper, robot.limits.drives)
        ]
        self.status = np.full(self.n, -1)
        self.actual = np.full(self.n, np.nan)
        self._missing = np.zeros(self.n, dtype=int)
        self._heartbeat_from = 0
        self._rebooted = False
        self._emcy_seen: list = []  # (axis, code, register) of every EMCY since enable() began

    @property
    def frames(self) -> list:
        return self.master.frames

    # --- start-up and the CiA 402 state machine ---------------------------------------------------
    def configure(self, period: float) -> None:
        """The NMT and SDO start-up for host period ``period`` [s] (again only if the period changed).

        Raises:
            ConfigError: a rate over the bus-load limit (real interfaces), or a start-up failure.
        """
        period = number("period", period, lo=0.0, lo_open=True, hi=1.0, unit="s")
        if self.interface != "virtual":  # a real 1 Mbit/s bus cannot carry what the in-process one does
            check_bus_load(self.n, 1.0 / period, self.master.bitrate, frames=self.master.period_frames)
        if self.master.configured_period != period:
            self.master.configure(period, self.axis_limits)
            self._rebooted = False

    def _exchange(self, controlword: int, targets: np.ndarray) -> Exchange:
        ex = self.master.exchange(controlword, targets)
        self._emcy_seen += ex.emcy
        for i, r in ex.replies.items():
            self.status[i], self.actual[i] = r.statusword, r.actual
        if ex.booted:
            self._rebooted = True
        return ex

    def _command_all(self, controlword: int, periods: int = 1) -> None:
        targets = np.where(np.isfinite(self.actual), self.actual, self._fallback_targets())
        for _ in range(periods):
            self._exchange(controlword, targets)

    def _fallback_targets(self) -> np.ndarray:
        return (self.robot.stroke_lower + self.robot.stroke_upper) / 2

    def enable(self, period: float | None = None, timeout_periods: int = 10) -> np.ndarray:
        """Configure (if needed) and bring every drive to *operation enabled* holding its actual
        position; returns the positions.

        Raises:
            ConfigError: the start-up failed.
            StreamError: a drive does not reach operation enabled (the message names it and its state).
        """
        self.configure(period or self.master.configured_period or DEFAULT_PERIOD)
        S, C = L.Statusword, L.Controlword
        self.actual[:] = np.nan  # only positions reported now are held
        self._emcy_seen = []
        self._exchange(C.SHUTDOWN, self._fallback_targets())  # learn positions; disabled drives stay disabled
        for cw in (C.SHUTDOWN, C.SWITCH_ON):
            self._command_all(cw)
        for _ in range(timeout_periods):
            self.status[:] = -1  # only this period's replies count: a stale "enabled" is no evidence
            if not np.all(np.isfinite(self.actual)):  # never enable an axis at a target it did not report
                self._command_all(C.SWITCH_ON)
                continue
            self._command_all(C.ENABLE_OPERATION)  # target = actual: nothing jumps
            if np.all((self.status & S.MASK) == S.OPERATION_ENABLED):
                self._missing[:] = 0
                self._heartbeat_from = self.master.period_index
                return self.actual.copy()
        bad = [
            f"{self.master.who(i)}: {state_name(int(s)) if s >= 0 else 'no reply'}"
            for i, s in enumerate(self.status)
            if s < 0 or (s & S.MASK) != S.OPERATION_ENABLED
        ]
        emcy = [f"EMCY 0x{code:04x} from {self.master.who(i)} ({L.EMCY_CODES.get(code, 'drive fault')})"
                for i, code, _ in self._emcy_seen]  # fmt: skip
        raise StreamError("drives not enabled: " + "; ".join(bad) + ("; " + "; ".join(emcy) if emcy else ""))

    def quick_stop(self) -> None:
        """Quick stop on every axis (two periods); nothing to do before the start-up completed."""
        if self.master.configured_period is not None:
            self._command_all(L.Controlword.QUICK_STOP, periods=2)

    def recover(self) -> np.ndarray:
        """Fault reset, then re-enable at the actual position (no jump); a node that rebooted is
        configured again first (NMT and SDO start-up). Returns the positions."""
        period = self.master.configured_period
        if self._rebooted and period is not None:
            self.master.configured_period = None
            self.configure(period)
        self._command_all(L.Controlword.DISABLE_VOLTAGE)
        self._command_all(L.Controlword.FAULT_RESET)
        return self.enable()

    # --- one period of motion -----------------------------------------------------------------------
    def cycle(self, targets: np.ndarray, reference: np.ndarray | None = None) -> Cycle:
        """One period of motion: send ``targets`` [m or rad] and check what comes back.

        ``reference``: the set-points the replies should be near (the previous period's), for the
        host following check. Stops are decided here for the streamer and the closed loop alike.
        """
        ex = self._exchange(L.Controlword.ENABLE_OPERATION, targets)
        S, m = L.Statusword, self.master
        actual, statusword = np.full(self.n, np.nan), np.full(self.n, -1)
        events, stop, latency = [], None, []
        for i in range(self.n):
            r = ex.replies.get(i)
            if r is None:
                self._missing[i] += 1
                if self._missing[i] >= self.reply_watchdog:
                    stop = f"no reply from {m.who(i)} for {self._missing[i]} periods"
                continue
            self._missing[i] = 0
            actual[i], statusword[i] = r.actual, r.statusword
            latency.append(r.latency)
            if (r.statusword & S.MASK) != S.OPERATION_ENABLED:
                stop = f"{m.who(i)} in {state_name(r.statusword)}"
            elif reference is not None and abs(r.actual - reference[i]) > self.following_limit:
                stop = (
                    f"{m.who(i)} reports {r.actual:.6f}, {abs(r.actual - reference[i]):.4g} from its set-point "
                    f"(host following limit {self.following_limit:g})"
                )
        for i, code, _register in ex.emcy:
            events.append(f"EMCY from {m.who(i)}: 0x{code:04x} {L.EMCY_CODES.get(code, '')}".strip())
            stop = stop or f"EMCY 0x{code:04x} from {m.who(i)}"
        for i in ex.booted:
            events.append(f"{m.who(i)} rebooted (boot-up message): its SDO configuration and PDO mapping are lost")
            stop = stop or f"{m.who(i)} rebooted"
        since = m.period_index - np.maximum(m.last_heartbeat, self._heartbeat_from)
        stale = [i for i in range(self.n) if since[i] * m.configured_period > self.heartbeat_timeout]
        if stale and stop is None:
            stop = f"heartbeat lost from {', '.join(m.who(i) for i in stale)}"
        return Cycle(actual, statusword, ex.late, latency if self.clock == "wall" else [], events, stop)

    # --- streaming ----------------------------------------------------------------------------
    def stream(
        self,
        q: np.ndarray,
        dt: float,
        recover: bool = False,
        enable: bool = True,
        on_reply: OnReply | None = None,
        approach: bool = False,
    ) -> StreamLog:
        """Send a set-point trajectory ``(steps, n_act)`` at period ``dt``.

        Args:
            recover: after a quick stop, reset the fault and re-enable holding the actual position.
            enable: run :meth:`enable` first (configuring the drives for period ``dt``).
            on_reply: ``on_reply(k, actual (n,))`` after each period (closed loop); may return a new
                set-point row for step ``k + 1``.
            approach: where the drives report positions more than one period's motion at their velocity limit
                from the first set-point, first stream a checked PMP motion there
                (:func:`~pkpmp.bus.approach.approach_path`; its steps come first in the log,
                :attr:`StreamLog.approach_steps`); without it such a trajectory is refused.

        Raises:
            LimitError: the trajectory (or the approach) breaks a limit, or starts away from the drives without
                ``approach``; nothing was sent beyond the enable sequence, and the drives are quick-stopped.
        """
        validate_trajectory(self.robot, q, dt, self.max_velocity)
        if self.check_limits and (why := path_violation(self.robot, q, dt)) is not None:
            raise LimitError(f"trajectory refused before the first set-point: {why} (pkpmp check lists the limits)")
        q = np.array(q, dtype=float)
        steps, n = q.shape
        log = StreamLog(
            np.arange(steps) * dt,
            q.copy(),
            np.full((steps, n), np.nan),
            np.full((steps, n), -1),
            np.full((steps, n), NOT_SENT),
        )
        if enable:
            startups = self.master.startups
            try:
                start = self.enable(dt)
            except KeyboardInterrupt:
                self.stop_after(log, 0, len(self.frames))
                raise StreamInterrupted(log) from None
            if self.master.startups > startups:
                log.startup_time = self.master.startup_time
                log.events += [(0, f"start-up: {note}") for note in self.master.startup_notes]
            one_period = min(lim.velocity for lim in self.axis_limits) * dt
            if np.max(np.abs(start - q[0])) > one_period:
                try:
                    if not approach:
                        raise LimitError(
                            f"trajectory starts {np.max(np.abs(start - q[0])):.4g} away from the actual positions "
                            f"{np.round(start, 6)} (more than one period at the drives' velocity limit, "
                            f"{one_period:.3g}): move there first, or stream with approach (--approach)"
                        )
                    path = approach_path(self.robot, start, q[0], dt, min(lim.velocity for lim in self.axis_limits))
                except LimitError:
                    with _signals_held():
                        self.quick_stop()  # enabled and holding: stop them before refusing
                    raise
                log = log.with_approach(path, dt)
                q = np.concatenate([path, q])
        elif self.master.configured_period != dt:
            raise ConfigError(
                f"the drives run at period {self.master.configured_period} s, not {dt:g} s: stream with enable=True"
            )
        # Wall clock: no garbage-collector pauses (several ms with torch loaded) inside the loop.
        gc_was_enabled = gc.isenabled()
        if self.clock == "wall":
            gc.disable()
        try:
            return self._stream(log, q, dt, recover, on_reply)
        finally:
            if gc_was_enabled:
                gc.enable()

    def _stream(self, log: StreamLog, q: np.ndarray, dt: float, recover: bool, on_reply: OnReply | None) -> StreamLog:
        steps = q.shape[0]
        t_start = time.perf_counter()
        k, frames_at_step = 0, len(self.frames)
        try:
            for k in range(steps):
                frames_at_step = len(self.frames)
                if self.clock == "wall":  # sleep to 0.3 ms before the period starts, then spin (low jitter, low CPU)
                    target_t = t_start + k * dt
                    while (now := time.perf_counter()) < target_t:
                        if target_t - now > 0.0003:
                            time.sleep(target_t - now - 0.0003)
                    log.send_jitter.append(time.perf_counter() - target_t)
                cycle = self.cycle(log.commanded[k], log.commanded[k - 1] if k > 0 else None)
                account(log, k, cycle)
                stop_reason = cycle.stop_reason
                if on_reply is not None and stop_reason is None:
                    row = on_reply(k, log.actual[k].copy())
                    if row is not None and k + 1 < steps:
                        row = np.asarray(row, dtype=float)
                        validate_trajectory(self.robot, np.stack([log.commanded[k], row]), dt, self.max_velocity)
                        log.commanded[k + 1] = row
                if stop_reason is not None:
                    self._stop(log, k, stop_reason, recover)
                    break
        except BaseException as e:  # Ctrl-C, or an error in an on_reply callback: never leave drives running
            self.stop_after(log, k, frames_at_step, interrupted=isinstance(e, KeyboardInterrupt))
            if isinstance(e, KeyboardInterrupt):
                raise StreamInterrupted(log) from None
            raise
        if self.clock == "wall" and self.master.reply_timeout:  # replies still on their way count as late
            time.sleep(self.master.reply_timeout)
        account_late(log, steps, self.master.drain_late())
        log.frames, log.pdo_layouts = list(self.frames), dict(self.master.layouts)
        return log

    def _stop(self, log: StreamLog, k: int, reason: str, recover: bool) -> None:
        log.events.append((k, f"quick stop: {reason}"))
        log.stopped_at = k
        self.quick_stop()
        if recover:
            try:
                positions = self.recover()
            except (StreamError, ConfigError) as e:  # the log keeps everything; the drives stay stopped
                log.events.append((k, f"recovery failed: {e}; the drives stay stopped"))
            else:
                log.events.append(
                    (
                        k,
                        "fault reset; re-enabled holding the actual position "
                        + np.array2string(positions, precision=6),
                    )
                )

    def stop_after(self, log: StreamLog, k: int, frames_at_step: int, interrupted: bool = True) -> None:
        """Ctrl-C / SIGTERM (or an error) at step ``k``: quick-stop every axis (signals held until it is
        sent) and complete the accounting: set-points of step ``k`` that never left are *not sent*."""
        rpdo_axis = self.master.rpdo_axis
        sent = {rpdo_axis[aid] for _, d, aid, _ in self.frames[frames_at_step:] if d == "tx" and aid in rpdo_axis}
        for i in range(self.n):
            if i not in sent:
                log.outcome[k, i] = NOT_SENT
        log.stopped_at, log.interrupted = k, interrupted
        why = "interrupted (Ctrl-C or SIGTERM)" if interrupted else "stopped by an error"
        with _signals_held():
            try:
                self.quick_stop()
                log.events.append((k, f"{why}: quick stop sent to every axis"))
            except (can.CanError, OSError, StreamError) as e:
                log.events.append((k, f"{why}; the quick stop could not be sent: {e}"))
        log.frames, log.pdo_layouts = list(self.frames), dict(self.master.layouts)

    def shutdown(self) -> None:
        self.master.shutdown()

    def __enter__(self) -> Streamer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.shutdown()


def account_late(log: StreamLog, steps: int, late: dict) -> None:
    """Replies that arrived after the last period: each acknowledges the latest unanswered step of its axis."""
    for i, count in late.items():
        for _ in range(count):
            lost = np.flatnonzero(log.outcome[:steps, i] == LOST)
            if len(lost):
                log.outcome[lost[-1], i] = LATE
