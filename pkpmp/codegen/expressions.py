"""A robot's kinematics and one PMP step as CasADi expressions, ready for C code generation.

The closed form of :mod:`pkpmp.kinematics.closed_form`, written once more in CasADi's symbolic scalars (``SX``):
the anchors ``P_g = t + R(rpy) P_i`` with ``R = Rz(yaw) Ry(pitch) Rx(roll)``, then per leg

- length leg: ``q = base + sign |P_g - B|``;
- rotary leg: ``th = atan2(B, A) + s acos(c / hypot(A, B))`` with ``d = P_g - C``, ``A = 2 d.r0``,
  ``B = 2 d.(n x r0)``, ``c = |d|^2 + |r0|^2 - l_f^2``, plus the actuator's offset;

and ``J_inv = dq/dT`` by CasADi's algorithmic differentiation of the same expression (the Python closed form
differentiates by hand: the two agree to rounding, which the tests check). The PMP step is the engine's
(:func:`pkpmp.pmp.engine._pose_rate`) for the mapping pkpmp uses by default -- the admittance with the metric
updated every step on a square robot, where the map is ``J_inv^-1``: ``dT = S J^-1 F``, with actuator damping
``(I + S J^-1 D J) dT = S J^-1 F`` -- then ``T' = T + dt dT`` and the kinematics at ``T'``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from pkpmp.errors import ConfigError
from pkpmp.kinematics.closed_form import ClosedFormKinematics
from pkpmp.pmp.engine import PMPConfig
from pkpmp.robot.description import Robot

__all__ = ["kinematics_function", "step_function"]


def _rotation(rpy: Any) -> Any:
    import casadi as ca

    cr, sr = ca.cos(rpy[0]), ca.sin(rpy[0])
    cp, sp = ca.cos(rpy[1]), ca.sin(rpy[1])
    cy, sy = ca.cos(rpy[2]), ca.sin(rpy[2])
    Rx = ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, cr, -sr), ca.horzcat(0, sr, cr))
    Ry = ca.vertcat(ca.horzcat(cp, 0, sp), ca.horzcat(0, 1, 0), ca.horzcat(-sp, 0, cp))
    Rz = ca.vertcat(ca.horzcat(cy, -sy, 0), ca.horzcat(sy, cy, 0), ca.horzcat(0, 0, 1))
    return Rz @ Ry @ Rx


def kinematics_function(robot: Robot) -> Any:
    """``casadi.Function("pkpmp_kinematics", [T], [q_a, J_inv])`` of a robot whose legs have a closed form.

    Raises:
        KinematicsError: a leg without a closed form (the generic path is not exported yet).
        ConfigError: a task that is not ``x, y, z[, roll, pitch, yaw]``.
    """
    import casadi as ca

    cf = ClosedFormKinematics(robot)
    if robot.n_pose not in (3, 6):
        raise ConfigError(f"the C export needs a task x, y, z[, roll, pitch, yaw]; {robot.name} has "
                          f"{list(robot.pose_names)}")  # fmt: skip
    T = ca.SX.sym("T", robot.n_pose)
    R = _rotation(T[3:6]) if robot.n_pose == 6 else ca.SX.eye(3)
    q = []
    for leg, offset in zip(cf.geometry, robot.actuator_offsets):
        P = T[0:3] + R @ ca.DM(leg.anchor)
        v = P - ca.DM(leg.pivot)
        if leg.kind == "rotary":
            assert leg.arm is not None and leg.motor_axis is not None
            r0, nxr = np.asarray(leg.arm), np.cross(leg.motor_axis, leg.arm)
            A = 2 * ca.dot(v, ca.DM(r0))
            B = 2 * ca.dot(v, ca.DM(nxr))
            c = ca.dot(v, v) + float(r0 @ r0) - float(leg.forearm) ** 2
            q.append(ca.atan2(B, A) + float(leg.branch) * ca.acos(c / ca.sqrt(A * A + B * B)) + float(offset))
        else:
            q.append(float(leg.length_base) + float(leg.length_sign) * ca.norm_2(v))
    q_a = ca.vertcat(*q)
    return ca.Function("pkpmp_kinematics", [T], [q_a, ca.jacobian(q_a, T)], ["T"], ["q_a", "J_inv"])


def step_function(robot: Robot, cfg: PMPConfig) -> Any:
    """``casadi.Function("pkpmp_step", [T, q, J, q_ref, dq_ref], [T', q', J', F, dT])``: one PMP step with
    ``cfg``'s gains baked in (model feedback: ``q'`` and ``J'`` are the kinematics at ``T'``).

    Raises:
        ConfigError: a setting the export does not carry (another mapping or feedback, a time base, a robot that
            is not square); the message names it.
    """
    import casadi as ca

    n_act, n_pose = robot.n_act, robot.n_pose
    unsupported = [
        (cfg.mapping != "admittance" or cfg.admittance != "metric_updated", f"mapping {cfg.mapping!r} / admittance "
         f"{cfg.admittance!r} (the export carries the admittance with the updated metric, pkpmp's default)"),
        (cfg.feedback != "model", f"feedback {cfg.feedback!r} (the export carries feedback 'model')"),
        (cfg.time_base != "none", f"time base {cfg.time_base!r} (the export carries 'none')"),
        (n_act != n_pose, f"{n_act} actuators for {n_pose} task coordinates (the export needs a square robot)"),
    ]  # fmt: skip
    for bad, what in unsupported:
        if bad:
            raise ConfigError(f"pkpmp export c does not carry {what}")
    kin = kinematics_function(robot)

    def vec(value: Any, n: int) -> np.ndarray:
        return np.broadcast_to(np.asarray(value, dtype=float), (n,)).copy()

    K, D = vec(cfg.K, n_act), vec(cfg.D, n_act)
    S = (1 - vec(cfg.B_Q, n_pose)) * vec(cfg.C, n_pose)
    T, q, q_ref, dq_ref = (ca.SX.sym(s, n) for s, n in (("T", n_pose), ("q", n_act), ("q_ref", n_act),
                                                          ("dq_ref", n_act)))  # fmt: skip
    J = ca.SX.sym("J", n_act, n_pose)
    F = ca.DM(K) * (q_ref - q)
    if D.any():
        F = F + ca.DM(D) * dq_ref
        G = ca.diag(ca.DM(S)) @ ca.inv(J)
        dT = ca.solve(ca.SX.eye(n_pose) + G @ ca.diag(ca.DM(D)) @ J, G @ F)
        F = F - ca.DM(D) * (J @ dT)
    else:
        dT = ca.DM(S) * ca.solve(J, F)
    T_new = T + dT * cfg.dt
    q_new, J_new = kin(T_new)
    return ca.Function("pkpmp_step", [T, q, J, q_ref, dq_ref], [T_new, q_new, J_new, F, dT],
                       ["T", "q", "J", "q_ref", "dq_ref"], ["T_next", "q_next", "J_next", "F", "dT"])  # fmt: skip
