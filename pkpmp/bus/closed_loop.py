"""Closed loop over the bus: PMP's measured-feedback mode driven by the drives' replies,
and the calibration data collection that lets a learned schema absorb a real machine's errors.

:func:`run_pmp_on_bus` runs :func:`~pkpmp.pmp.engine.run_pmp` with ``feedback="measured"``:
at each step the schema's actuator coordinates of the new pose go out as set-points, one SYNC
later the drives' reported positions come back and close the spring, so PMP corrects towards
the target with what the drives report (lag, quantisation, geometry error included). A
set-point that would be invalid (non-finite, out of stroke, too fast) is never sent: the step
returns NaN and the engine's guard stops the run.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from pkpmp.bus.approach import approach_path
from pkpmp.bus.dictionary import DRIVE_EDS, EdsSpec, period_frames
from pkpmp.bus.drives import FakeDrives, Plant
from pkpmp.bus.faults import Fault
from pkpmp.bus.streamer import NOT_SENT, Streamer, StreamInterrupted, StreamLog, account, validate_trajectory
from pkpmp.bus.timing import check_bus_load
from pkpmp.errors import ConfigError, LimitError
from pkpmp.kinematics.safety import path_violation, safety_model
from pkpmp.kinematics.schema import BodySchema
from pkpmp.pmp.engine import PMPConfig, PMPResult, WrenchCallback, run_pmp
from pkpmp.robot.description import Robot
from pkpmp.validation import integer, vector

if TYPE_CHECKING:
    from pkpmp.codegen.compiled import CompiledExport

__all__ = ["run_pmp_on_bus", "run_compiled_on_bus", "collect_calibration"]


class _BusLoop:
    """What the closed loop does on the bus around the PMP step, whichever computes it: the drives enabled at the
    run's period, a checked approach where the model's first set-point is not where the drives are, then each
    period a set-point checked before it is sent, one :meth:`~pkpmp.bus.streamer.Streamer.cycle`, the reply."""

    def __init__(self, robot: Robot, streamer: Streamer, dt: float, steps: int, first: np.ndarray):
        n = robot.n_act
        self.robot, self.streamer, self.dt = robot, streamer, dt
        start = streamer.enable(dt)
        self.vmax = min(lim.velocity for lim in streamer.axis_limits)  # what the drives were told (0x607F)
        self.approached = 0
        if np.max(np.abs(first - start)) > self.vmax * dt:
            # The schema's first set-point is where it believes pose0 is, not where the drives are (a model that is
            # not the machine): get there with a checked approach instead of a jump the drives would refuse.
            path = approach_path(robot, start, first, dt, self.vmax)
            approach_log = streamer.stream(np.concatenate([path, first[None]]), dt, enable=False)
            if approach_log.stopped_at is not None:
                raise LimitError(f"the approach to the closed loop's start stopped: {approach_log.events[-1][1]}")
            start, self.approached = streamer.actual.copy(), len(path) + 1
        self.start = start
        self.log = StreamLog(np.arange(steps) * dt, np.full((steps, n), np.nan), np.full((steps, n), np.nan),
                             np.full((steps, n), -1), np.full((steps, n), NOT_SENT))  # fmt: skip
        self.last_q, self.last_k = start.copy(), -1

    def _stop(self, k: int, reason: str) -> np.ndarray:
        self.log.events.append((k, f"quick stop: {reason}"))
        self.log.stopped_at = k
        self.streamer.quick_stop()
        return np.full(self.robot.n_act, np.nan)

    def exchange(self, k: int, q_cmd: np.ndarray) -> np.ndarray:
        """Send step ``k``'s set-point (never one that is non-finite, out of stroke or too fast) and return the
        drives' reply; NaN, and the drives quick-stopped, where either fails."""
        try:
            validate_trajectory(self.robot, np.stack([self.last_q, q_cmd]), self.dt, self.vmax)
        except LimitError as e:
            return self._stop(k, f"refused to send the set-point: {e}")
        self.log.commanded[k] = q_cmd
        self.last_k = k
        cycle = self.streamer.cycle(q_cmd, reference=self.last_q if k > 0 else None)
        account(self.log, k, cycle)
        if cycle.stop_reason is not None or not np.all(np.isfinite(cycle.actual)):
            return self._stop(k, cycle.stop_reason or "a reply is missing")
        self.last_q = q_cmd
        return cycle.actual

    def interrupted(self, e: BaseException) -> None:
        """Ctrl-C or an error mid-run: the drives are stopped before anything else."""
        self.streamer.stop_after(self.log, max(self.last_k, 0), len(self.streamer.frames),
                                 interrupted=isinstance(e, KeyboardInterrupt))  # fmt: skip
        if isinstance(e, KeyboardInterrupt):
            raise StreamInterrupted(self.log) from None

    def finish(self) -> StreamLog:
        self.log.frames, self.log.pdo_layouts = list(self.streamer.frames), dict(self.streamer.master.layouts)
        if self.approached:
            self.log.events.insert(0, (0, f"approach: {self.approached} steps from the drives' positions to the "
                                          "schema's first set-point before the closed loop"))  # fmt: skip
        return self.log


def run_pmp_on_bus(
    schema: BodySchema,
    q_target: torch.Tensor,
    pose0: torch.Tensor,
    cfg: PMPConfig,
    streamer: Streamer,
    wrench: WrenchCallback | None = None,
) -> tuple[PMPResult, StreamLog]:
    """PMP with measured feedback from the drives (one target; the bus carries one robot).

    Each step is one :meth:`~pkpmp.bus.streamer.Streamer.cycle`, the same period and checks as a
    stream (reply watchdog, statusword, EMCY, heartbeat, reboot, host following limit); a set-point
    that is non-finite, out of stroke or faster than the drives allow is never sent. The run respects the
    robot's limits (its fields and step control, :func:`~pkpmp.pmp.run_pmp` with ``safety``) unless the
    streamer was built with ``check_limits=False``. Where the schema's set-point at ``pose0`` is more than one period's
    motion (at the drives' velocity limit) from the drives' positions -- a model that is not the machine --, a
    checked approach (:func:`~pkpmp.bus.approach.approach_path`) gets there first, and the log's first event says so.
    ``wrench``: the measured external wrench (e.g. the MuJoCo plant's ``task_wrench`` through a lambda) in the
    admittance law (:func:`~pkpmp.pmp.run_pmp`). :func:`run_compiled_on_bus` runs the same loop with the step of a
    C export (``pkpmp export c``).
    """
    robot = schema.robot
    n = robot.n_act
    with torch.no_grad():
        first = schema.q_a(torch.as_tensor(pose0).reshape(1, -1)).reshape(-1, n)[0].double().numpy()
    bus = _BusLoop(robot, streamer, cfg.dt, cfg.steps, first)

    def measure(k: int, pose: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            q_cmd = schema.q_a(pose).reshape(-1, n)[0].double().numpy()
        return torch.as_tensor(bus.exchange(k, q_cmd))[None]

    cfg = replace(cfg, feedback="measured")
    try:
        safety = safety_model(robot) if streamer.check_limits else None
        res = run_pmp(
            schema, q_target, pose0, cfg, measure=measure, q0=torch.as_tensor(bus.start), safety=safety, wrench=wrench
        )
    except BaseException as e:
        bus.interrupted(e)
        raise
    return res, bus.finish()


def run_compiled_on_bus(
    export: CompiledExport, q_target: np.ndarray, streamer: Streamer, pose0: np.ndarray | None = None
) -> tuple[PMPResult, StreamLog]:
    """:func:`run_pmp_on_bus` with the PMP step of a compiled C export (:func:`pkpmp.codegen.load_export`) each
    period instead of Python's: per period ``pkpmp_loop_setpoint`` (the step, its set-point), the bus exchange
    (python-canopen, the same checks), ``pkpmp_loop_feedback`` (the drives' positions close the spring; pkpmp's
    guard). The gains and period are the export's.

    Raises:
        ConfigError: a streamer that checks the robot's limits (the export does not carry them: build it with
            ``check_limits=False``), or an export of another robot.
    """
    from pkpmp.codegen.compiled import C_STATUS, CompiledKinematics, export_config
    from pkpmp.pmp.engine import divergence_reason, plan_pmp

    robot = export.robot
    if streamer.robot.geometry_hash != robot.geometry_hash:
        raise ConfigError(f"the export was made for {robot.name}; the streamer drives {streamer.robot.name}")
    if streamer.check_limits:
        raise ConfigError("the C export does not carry the robot's limits (passive joints, collisions, singularities)"
                          ": build the streamer with check_limits=False to close the loop in C")  # fmt: skip
    cfg = export_config(export.meta)
    pose0 = robot.home_pose if pose0 is None else np.asarray(pose0, dtype=float)
    q_target = vector("q_target", q_target, robot.n_act, lo=-1e3, hi=1e3)
    first = export.kinematics(pose0)[0]
    bus = _BusLoop(robot, streamer, cfg.dt, cfg.steps, first)
    # the reference and targets as the Python engine plans them (from the drives' start)
    plan = plan_pmp(CompiledKinematics(export), torch.as_tensor(q_target)[None], torch.as_tensor(pose0), cfg,
                    q0=torch.as_tensor(bus.start))  # fmt: skip
    steps = cfg.steps
    pose, qs = np.empty((steps + 1, robot.n_pose)), np.empty((steps + 1, robot.n_act))
    force, rate = np.zeros((steps + 1, robot.n_act)), np.zeros((steps + 1, robot.n_pose))
    loop = export.loop(q_target, pose0, bus.start)
    pose[0], qs[0] = loop.state()[:2]
    status, valid = "ok", steps
    try:
        for k in range(steps):
            actual = bus.exchange(k, loop.setpoint())
            code = loop.feedback(actual)
            T, q, F, dT = loop.state()
            if code != 0:
                status, valid = f"diverged: {divergence_reason(*C_STATUS[code])} at step {k + 1}", k
                pose[k + 1 :], qs[k + 1 :] = T, q  # the trajectory holds its last valid state
                break
            pose[k + 1], qs[k + 1], force[k], rate[k] = T, q, F, dT
    except BaseException as e:
        bus.interrupted(e)
        raise
    force[steps], rate[steps] = force[steps - 1], rate[steps - 1]

    def batch(x: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(x)[:, None]

    res = PMPResult(plan.time, batch(pose), batch(qs), plan.q_ref, batch(force), batch(rate), plan.q_target,
                    (status,), np.array([valid]), float("nan"), plan.schema)  # fmt: skip
    return res, bus.finish()


def collect_calibration(
    streamer: Streamer, drives: FakeDrives, q_path: np.ndarray, dt: float, tracker_noise: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Stream a set-point path and record, at every step, the tracker pose and the reported positions.

    Both are taken at the same instant, so every step is a valid (pose, actuator) pair of the real
    machine -- no need to stop and settle at each pose.

    Returns:
        ``poses (m, n_pose)`` [m, rad] from the tracker and ``q (m, n_act)`` reported by the drives.
    """
    poses, qs = [], []

    def record(k: int, actual: np.ndarray) -> None:
        if np.all(np.isfinite(actual)):
            poses.append(drives.tracker_pose(noise=tracker_noise))
            qs.append(actual)

    log = streamer.stream(q_path, dt, on_reply=record)
    if log.stopped_at is not None:
        raise LimitError(f"calibration stream stopped at step {log.stopped_at}: {log.events[-1][1]}")
    return np.array(poses), np.array(qs)


def stream_trajectory(
    robot: Robot,
    q: np.ndarray,
    dt: float,
    interface: str = "virtual",
    channel: str = "pkpmp",
    clock: str = "lockstep",
    faults: Sequence[Fault] = (),
    recover: bool = False,
    drives: FakeDrives | None = None,
    eds: EdsSpec | None = None,
    node_ids: Iterable[int] | None = None,
    bitrate: float = 1e6,
    check_limits: bool = True,
    approach: bool = False,
    drives_at: np.ndarray | None = None,
    plant: Plant | None = None,
) -> StreamLog:
    """Stream a set-point trajectory ``(steps, n_act)``; on the virtual bus, to fake drives started here
    (described by ``eds``, default the shipped generic servo, with ``node_ids``, default 1..n), powered up at
    ``drives_at`` [m or rad] (default: the first set-point). A trajectory that breaks one of the robot's limits
    is refused before anything is created (``check_limits=False``: the caller has checked it,
    :func:`~pkpmp.kinematics.safety.path_violation`). ``approach``: where the drives are elsewhere, first a
    checked PMP motion to the first set-point (:meth:`~pkpmp.bus.streamer.Streamer.stream`). ``plant``: the
    physics behind the fake drives (:class:`~pkpmp.sim.plant.MujocoPlant`); the log's ``plant_pose`` is then the
    output pose its tracker measured at the end.

    With a real ``interface`` (e.g. ``socketcan``) no fake drives are created: the real drives answer,
    configured through their ``eds`` (one file for all, or one per node).
    """
    eds = DRIVE_EDS if eds is None else eds
    if drives_at is not None:
        drives_at = vector("drives_at", drives_at, robot.n_act, lo=-1e3, hi=1e3)
    if check_limits:
        validate_trajectory(robot, q, dt, np.inf)  # shape, finite, strokes: before the path's forward kinematics
        if (why := path_violation(robot, q, dt)) is not None:
            raise LimitError(f"trajectory refused before the first set-point: {why} (pkpmp check lists the limits)")
    if faults and drives is None and interface != "virtual":
        raise ConfigError(
            f"fault injection needs the fake drives (interface 'virtual'); on {interface!r} the real drives answer "
            "and the faults would do nothing"
        )
    if clock == "lockstep" and drives is None and interface != "virtual":
        raise ConfigError(
            f"the lockstep clock steps the fake drives (interface 'virtual'); with interface {interface!r} the "
            "real drives keep their own time: use clock 'wall'"
        )
    if interface != "virtual":  # before opening the adapter: a rate the bus cannot carry is refused first
        check_bus_load(robot.n_act, 1.0 / dt, bitrate, frames=period_frames(eds))
    own = drives is None and interface == "virtual"
    if own:
        drives = FakeDrives(
            robot,
            channel=channel,
            interface=interface,
            faults=tuple(faults),
            initial_reported=np.asarray(q)[0] if drives_at is None else drives_at,
            eds=eds,
            node_ids=node_ids,
            plant=plant,
        )
    if clock == "wall" and drives is not None:
        drives.start()
    streamer = Streamer(
        robot,
        channel=channel,
        interface=interface,
        clock=clock,
        drives=drives if clock == "lockstep" else None,
        reply_timeout=0.8 * dt,
        eds=eds,
        node_ids=node_ids,
        bitrate=bitrate,
        check_limits=False,  # checked above
    )
    try:
        log = streamer.stream(q, dt, recover=recover, approach=approach)
        if drives is not None and drives.plant is not None:
            log.plant_pose = drives.tracker_pose()
        return log
    finally:
        streamer.shutdown()
        if own and drives is not None:
            drives.shutdown()


def stream_result(robot: Robot | PMPResult, result: PMPResult | None = None, sample: int = 0, **kw: Any) -> StreamLog:
    """Stream one sample of a PMP result (its actuator states) at the result's time step.

    Call as ``stream_result(result)`` (the result knows its robot) or ``stream_result(robot, result)``.

    Raises:
        ConfigError: a result of another robot, or a sample it does not have.
    """
    if isinstance(robot, PMPResult):  # stream_result(result): the result knows its robot
        result = robot
        robot = result.schema.robot
    if result is None:
        raise ConfigError("stream_result(robot, result): give the PMP result to stream")
    if result.schema.robot.geometry_hash != robot.geometry_hash:
        raise ConfigError(
            f"the result was made for {result.schema.robot.name} (geometry {result.schema.robot.geometry_hash}), "
            f"not {robot.name} ({robot.geometry_hash})"
        )
    sample = integer("sample", sample, lo=0, hi=result.q_a.shape[1] - 1)
    dt = float(result.time[1] - result.time[0])
    return stream_trajectory(robot, result.q_a[:, sample].detach().cpu().numpy(), dt, **kw)
