"""MuJoCo as a fourth forward-kinematics solver: the exported model's servos hold the actuator coordinates and the
mechanism settles, gravity off; the output site's pose is MuJoCo's answer.

Each solve starts from the assembled home (``qpos0``), moves the servos' set-points from home to ``q_a`` on the
paper's minimum-jerk profile over :data:`RAMP` s (a step would saturate the drives' force limits and excite the
mechanism), then holds them until the pose moves less than :data:`SETTLED` per :data:`CHECK_EVERY` s (or
:data:`MAX_HOLD` s). With ``q_a`` consistent with the closures no force is left at rest, so what remains is
MuJoCo's own: its soft equality constraints (``solref``/``solimp`` of the export) and the settling. The servos'
force limits are off (a kinematic check; the plant keeps them). The tests hold it to 1 um and 1 urad of pkpmp's
forward kinematics on every bundled robot and example.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from pkpmp.errors import LimitError
from pkpmp.mechanism.coordinates import pose_vector
from pkpmp.robot.description import Robot
from pkpmp.sim.mjcf_export import EXPORT_DEFAULTS, ExportDefaults, MjcfExport, export_mjcf, mujoco_model, mujoco_module

__all__ = ["MAX_HOLD", "RAMP", "SETTLED", "MujocoRobot", "MujocoSolver", "MujocoSolve", "settle"]

#: the set-points' minimum-jerk move from home to the target [s]
RAMP = 1.0
#: the hold ends when the pose moves less than this per check [m or rad]
SETTLED = 1e-10
#: how often the hold checks the pose [s]
CHECK_EVERY = 0.1
#: the longest hold [s]
MAX_HOLD = 5.0
_COORDINATES = ("x", "y", "z", "roll", "pitch", "yaw")


@dataclass(frozen=True)
class MujocoSolve:
    """One solve: the settled ``pose`` [m, rad], the simulated time it took [s], the largest equality violation
    at the end [m or rad], and whether it settled within :data:`MAX_HOLD`."""

    pose: np.ndarray
    time: float
    constraint_violation: float
    settled: bool


class MujocoRobot:
    """A robot exported to MuJoCo, compiled, with its state and the output's pose as pkpmp reads it.

    Raises:
        PkpmpError: MuJoCo is missing, or the robot does not export.
    """

    def __init__(
        self,
        robot: Robot,
        gravity: bool,
        defaults: ExportDefaults = EXPORT_DEFAULTS,
        obstacles: tuple = (),
        payload: float = 0.0,
    ):
        self.robot = robot
        self.export: MjcfExport = export_mjcf(robot, gravity, defaults, obstacles, payload)
        self.model = mujoco_model(self.export)
        self._mj = mujoco_module()
        self.data = self._mj.MjData(self.model)
        self._out = self.model.site(self.export.output_site).id
        self._ref = self.model.site(self.export.reference_site).id
        self._cols = [_COORDINATES.index(c) for c in robot.task.coordinates] if len(robot.outputs) == 1 else None

    def pose(self) -> np.ndarray:
        """The output's pose in its reference frame at the current state (as pkpmp reads it) [m, rad]."""
        d = self.data
        Mo = pin.SE3(d.site_xmat[self._out].reshape(3, 3).copy(), d.site_xpos[self._out].copy())
        Mr = pin.SE3(d.site_xmat[self._ref].reshape(3, 3).copy(), d.site_xpos[self._ref].copy())
        full = pose_vector(Mr.inverse() * Mo)
        return full if self._cols is None else full[self._cols]


class MujocoSolver(MujocoRobot):
    """The robot's exported MuJoCo model (gravity off) as a forward-kinematics solver (module docstring)."""

    def __init__(self, robot: Robot, defaults: ExportDefaults = EXPORT_DEFAULTS):
        super().__init__(robot, gravity=False, defaults=defaults)
        # A kinematic check: the servos' force limits off (the plant keeps them). Measured: the Gepetto 5bar_linkage
        # (links of 25 kg and 6.5e5 kg in its description, drives of 1 N m) never settles with them, and agrees to
        # 1e-14 m without.
        self.model.actuator_forcelimited[:] = 0

    def solve(self, q_a: Any) -> MujocoSolve:
        """Settle at actuator coordinates ``q_a`` [m or rad] (module docstring).

        Raises:
            LimitError: ``q_a`` outside the strokes (the servos' control range would clip it).
        """
        self._mj.mj_resetData(self.model, self.data)
        settled = settle(self.robot, self.model, self.data, self.robot.home_q_a, q_a, self.pose)
        d = self.data
        violation = float(np.abs(d.efc_pos[: d.ne]).max()) if d.ne else 0.0
        return MujocoSolve(self.pose(), float(d.time), violation, settled)


def settle(robot: Robot, model: Any, data: Any, start: np.ndarray, q_a: Any, pose: Any) -> bool:
    """Move the servos' set-points from ``start`` to ``q_a`` [m or rad] on the minimum-jerk profile over :data:`RAMP`,
    then hold until ``pose()`` moves less than :data:`SETTLED` per :data:`CHECK_EVERY` (at most :data:`MAX_HOLD`);
    whether it settled.

    Raises:
        LimitError: ``q_a`` outside the strokes (the servos' control range would clip it).
    """
    mj = mujoco_module()
    q_a = np.asarray(q_a, dtype=float).reshape(robot.n_act)
    if not (np.all(q_a >= robot.stroke_lower) and np.all(q_a <= robot.stroke_upper)):
        raise LimitError(f"actuator coordinates {np.round(q_a, 6)} are outside the strokes: MuJoCo's servos clip")
    dt = model.opt.timestep
    for k in range(int(round(RAMP / dt))):
        s = min((k + 1) * dt / RAMP, 1.0)
        data.ctrl[:] = start + (10 * s**3 - 15 * s**4 + 6 * s**5) * (q_a - start)
        mj.mj_step(model, data)
    data.ctrl[:] = q_a
    every = int(round(CHECK_EVERY / dt))
    last = pose()
    for _ in range(int(round(MAX_HOLD / CHECK_EVERY))):
        mj.mj_step(model, data, nstep=every)
        now = pose()
        if np.abs(now - last).max() < SETTLED:
            return True
        last = now
    return False
