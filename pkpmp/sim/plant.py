"""A physics plant behind the fake CANopen drives: the robot exported to MuJoCo, gravity on, stepped through each
host period with the drives' set-points on its servos.

The fake drives (:class:`~pkpmp.bus.drives.FakeDrives` with ``plant=``) keep everything a drive does (NMT, SDO,
the CiA 402 state machine, the limits 0x607D / 0x607F, the watchdog, the following error window, faults) and
hand the motion to the plant: at each SYNC every drive in *operation enabled* puts its set-point (the actuator
coordinate ``q_a`` minus the encoder's zero error, rate-limited to the drive's velocity) on its servo, the plant
steps MuJoCo for one period (``round(period / timestep)`` steps), and every drive reports the simulated joint
(plus its zero error) as position actual 0x6064. A drive that is not enabled holds where it is (a brake). A
servo that saturates at its force limit falls behind, and the drive's following error window trips (EMCY
0x8611), as a real drive reports it. The tracker reads the output site (:meth:`MujocoPlant.tracker_pose`), the
force/torque sensor the tool (:meth:`MujocoPlant.wrench`).

The plant starts at the assembled home and, when the drives power up elsewhere, is first settled there
(:func:`~pkpmp.sim.solver.settle`, gravity on: where the servos hold the machine under its weight).
"""

from __future__ import annotations

import numpy as np

from pkpmp.errors import LimitError
from pkpmp.robot.description import Robot
from pkpmp.sim.mjcf_export import EXPORT_DEFAULTS, ExportDefaults
from pkpmp.sim.solver import MujocoRobot, settle

__all__ = ["MujocoPlant"]


class MujocoPlant(MujocoRobot):
    """The machine behind the fake drives (module docstring).

    Args:
        robot: the robot the plant is (its geometry; a calibrated or perturbed description makes another machine).
        gravity: gravity on (the default: the sag is part of what the plant shows).
        defaults: the export's stated values.
        obstacles: boxes ``((centre), (half sizes))`` [m, base frame] the tool can touch (an obstacle the robot
            touches: the servos press, and a following error beyond the drives' window faults them).
        payload: a mass the tool carries [kg] (the sag grows with it; beyond the servos' force limit the legs give
            way and the drives fault on their following error).
    """

    def __init__(
        self,
        robot: Robot,
        gravity: bool = True,
        defaults: ExportDefaults = EXPORT_DEFAULTS,
        obstacles: tuple = (),
        payload: float = 0.0,
    ):
        super().__init__(robot, gravity=gravity, defaults=defaults, obstacles=obstacles, payload=payload)
        self._ids = np.array([self.model.actuator(n).id for n in self.export.actuators])
        self._offsets = robot.actuator_offsets
        self._mj.mj_forward(self.model, self.data)
        self.data.ctrl[self._ids] = self.positions()
        self.held = np.zeros(robot.n_act, dtype=bool)

    def positions(self) -> np.ndarray:
        """``(n_act,)`` the simulated actuator coordinates ``q_a`` [m or rad]."""
        return self.data.actuator_length[self._ids] + self._offsets

    def settle_at(self, q_a: np.ndarray) -> bool:
        """Move the machine from where it is to actuator coordinates ``q_a`` and let it settle (before a run).

        Raises:
            LimitError: ``q_a`` outside the strokes.
        """
        return settle(self.robot, self.model, self.data, self.positions(), q_a, self.pose)

    def command(self, axis: int, q_a: float) -> None:
        """Servo ``axis`` to actuator coordinate ``q_a`` [m or rad] from now on."""
        if not np.isfinite(q_a):
            raise LimitError(f"set-point {q_a!r} of axis {axis} is not finite: nothing non-finite reaches the plant")
        self.data.ctrl[self._ids[axis]] = q_a
        self.held[axis] = False

    def hold(self, axis: int) -> None:
        """Hold ``axis`` where it is (a drive that is not enabled: its brake)."""
        if not self.held[axis]:
            self.data.ctrl[self._ids[axis]] = self.positions()[axis]
            self.held[axis] = True

    def ctrl(self, axis: int) -> float:
        """The servo's current set-point [m or rad]."""
        return float(self.data.ctrl[self._ids[axis]])

    def advance(self, duration: float) -> None:
        """Step MuJoCo through ``duration`` [s] (whole time steps, at least one)."""
        self._mj.mj_step(self.model, self.data, nstep=max(1, int(round(duration / self.model.opt.timestep))))

    def tracker_pose(self) -> np.ndarray:
        """The output's pose an external tracker measures [m, rad]."""
        return self.pose()

    def wrench(self) -> np.ndarray:
        """``(6,)`` force [N] and torque [N m] the tool's sensor reads, in the tool frame (MuJoCo's convention: what
        the output body exerts on the tool)."""
        self._mj.mj_rnePostConstraint(self.model, self.data)  # the sensors' forces at the current state
        self._mj.mj_sensorAcc(self.model, self.data)
        d, m = self.data, self.model
        out = []
        for name in self.export.sensors:
            s = m.sensor(name)
            out.append(d.sensordata[m.sensor_adr[s.id] : m.sensor_adr[s.id] + m.sensor_dim[s.id]])
        return np.concatenate(out)

    def task_wrench(self) -> np.ndarray:
        """The external wrench on the output in task coordinates [N along x, y, z of the reference frame; N m about
        the roll, pitch, yaw coordinates], from the tool's sensor: what the world (a contact, a push) exerts on
        the tool, ``-`` the sensor's reading, turned into the reference frame; the torque as the generalised force
        of the angles (``E^T tau`` with ``omega = E d(rpy)``)."""
        import torch

        from pkpmp.kinematics.pose import euler_rate_to_angular_velocity

        d = self.data
        R_tool = d.site_xmat[self.model.site("tool_site").id].reshape(3, 3)
        R_ref = d.site_xmat[self._ref].reshape(3, 3)
        w = -self.wrench()
        force, torque = R_ref.T @ (R_tool @ w[:3]), R_ref.T @ (R_tool @ w[3:])
        full = np.zeros(6)
        full[:3] = force
        rpy = self.pose() if self._cols is None else _full_pose(self.pose(), self._cols)
        E = euler_rate_to_angular_velocity(torch.as_tensor(rpy[3:])).numpy()
        full[3:] = E.T @ torque
        return full if self._cols is None else full[self._cols]


def _full_pose(pose: np.ndarray, cols: list[int]) -> np.ndarray:
    full = np.zeros(6)
    full[cols] = pose
    return full
