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

from pkpmp.errors import ConfigError, KinematicsError
from pkpmp.kinematics.closed_form import ClosedFormKinematics
from pkpmp.pmp.engine import PMPConfig
from pkpmp.robot.description import Robot

__all__ = ["kinematics_function", "per_axis", "step_function"]


def per_axis(value: Any, n: int) -> np.ndarray:
    """A gain given as a scalar or per actuator / coordinate (as :class:`~pkpmp.pmp.engine.PMPConfig` takes it), as
    ``(n,)`` floats."""
    return np.broadcast_to(np.asarray(value, dtype=float), (n,)).copy()


def _rotation(rpy: Any) -> Any:
    import casadi as ca

    cr, sr = ca.cos(rpy[0]), ca.sin(rpy[0])
    cp, sp = ca.cos(rpy[1]), ca.sin(rpy[1])
    cy, sy = ca.cos(rpy[2]), ca.sin(rpy[2])
    Rx = ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, cr, -sr), ca.horzcat(0, sr, cr))
    Ry = ca.vertcat(ca.horzcat(cp, 0, sp), ca.horzcat(0, 1, 0), ca.horzcat(-sp, 0, cp))
    Rz = ca.vertcat(ca.horzcat(cy, -sy, 0), ca.horzcat(sy, cy, 0), ca.horzcat(0, 0, 1))
    return Rz @ Ry @ Rx


def _mlp(params: list[tuple[Any, Any]], x: Any) -> Any:
    """pkpmp's MLP (:func:`pkpmp.learn.models.mlp`): linear layers with SiLU between them, the weights as constants."""
    import casadi as ca

    for i, (W, b) in enumerate(params):
        x = ca.DM(W.detach().double().numpy()) @ x + ca.DM(b.detach().double().numpy())
        if i < len(params) - 1:
            x = x / (1 + ca.exp(-x))  # SiLU: x sigmoid(x)
    return x


def _softplus(z: Any) -> Any:
    """torch's Softplus (beta 1, threshold 20): ``log1p(exp(z))``, ``z`` itself above 20."""
    import casadi as ca

    return ca.if_else(z > 20, z, ca.log1p(ca.exp(z)))


def _transform_layer(layer: Any, T: Any) -> Any:
    """The PINN's transform layer (:class:`pkpmp.learn.transform.TransformLayer`): its serial chain composed as
    :meth:`~pkpmp.learn.transform.TransformLayer.forward` composes it; the anchors ``(n, 3)`` rows."""
    import casadi as ca

    if not layer.task_is_pose_chain:
        raise ConfigError("the C export of a PINN needs the robot's own pose chain (a platform with 6 pose joints)")
    steps, anchors = layer.chain_constants()
    R: Any = None
    t: Any = ca.DM.zeros(3, 1)
    for kind, axis, (K, K2), oR, ot, idx in steps:
        if ot is not None:
            t = t + (ca.DM(ot.numpy()) if R is None else R @ ca.DM(ot.numpy()))
        if oR is not None:
            R = ca.DM(oR.numpy()) if R is None else R @ ca.DM(oR.numpy())
        if kind == "revolute":
            Rj = ca.DM.eye(3) + ca.sin(T[idx]) * ca.DM(K.numpy()) + (1 - ca.cos(T[idx])) * ca.DM(K2.numpy())
            R = Rj if R is None else R @ Rj
        elif kind == "prismatic":
            world = ca.DM(axis.numpy()) if R is None else R @ ca.DM(axis.numpy())
            t = t + world * T[idx]
    R = ca.DM.eye(3) if R is None else R
    return [t + R @ ca.DM(a) for a in anchors.numpy()]


def _learned(schema: Any, T: Any) -> Any:
    """``q_a(T)`` of a learned schema, its own layers and weights (float64 arithmetic on its float32 weights)."""
    import casadi as ca

    from pkpmp.learn.models import ANNSchema, PINNSchema, mlp_params

    def buf(name: str) -> Any:
        return ca.DM(getattr(schema, name).detach().double().numpy())

    params = mlp_params(schema.net)
    if type(schema) is ANNSchema:  # the paper's variants (raw inputs) differ: refused below
        x = 2 * (T - buf("pose_lo")) / buf("pose_span") - 1
        return buf("q_lo") + buf("q_span") * (0.5 + 0.5 * _mlp(params, x))
    if type(schema) is PINNSchema:
        P = ca.vertcat(*_transform_layer(schema.transform, T))
        z = _mlp(params, (P - buf("p_mean")) / buf("p_std"))
        return buf("q_base") + buf("q_span") * _softplus(z)
    raise ConfigError(f"pkpmp export c carries the closed form and the ann and pinn schemas; not {schema.kind}")


def kinematics_function(robot: Robot, schema: Any = None) -> Any:
    """``casadi.Function("pkpmp_kinematics", [T], [q_a, J_inv])``: the robot's closed form, or a learned schema
    (``ann``, ``pinn``) with its own layers and weights; ``J_inv`` by CasADi's differentiation in both.

    Raises:
        KinematicsError: a leg without a closed form (the generic path is not exported yet).
        ConfigError: a task that is not ``x, y, z[, roll, pitch, yaw]``, a schema kind the export does not carry.
    """
    import casadi as ca

    learned = schema is not None and not isinstance(schema, ClosedFormKinematics) and hasattr(schema, "net")
    if not learned:
        try:
            cf = ClosedFormKinematics(robot)
        except KinematicsError as e:
            raise KinematicsError(f"pkpmp export c: {e} (the generic path's Newton iterations are not exported "
                                  "yet)") from None  # fmt: skip
    if robot.n_pose not in (3, 6):
        raise ConfigError(f"the C export needs a task x, y, z[, roll, pitch, yaw]; {robot.name} has "
                          f"{list(robot.pose_names)}")  # fmt: skip
    if learned:
        # MX, not SX: the layers stay matrix products (CasADi's own loops over the weight arrays in the generated
        # code), where SX would expand every multiply-add of a 256 x 256 layer into its own expression
        X = ca.MX.sym("T", robot.n_pose)
        q_x = _learned(schema, X)
        return ca.Function("pkpmp_kinematics", [X], [q_x, ca.jacobian(q_x, X)], ["T"], ["q_a", "J_inv"])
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


def step_function(robot: Robot, cfg: PMPConfig, schema: Any = None) -> Any:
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
    kin = kinematics_function(robot, schema)

    K, D = per_axis(cfg.K, n_act), per_axis(cfg.D, n_act)
    S = (1 - per_axis(cfg.B_Q, n_pose)) * per_axis(cfg.C, n_pose)
    # MX symbols: the step calls the kinematics function (SX for a closed form, MX for a network) as one node
    T, q, q_ref, dq_ref = (ca.MX.sym(s, n) for s, n in (("T", n_pose), ("q", n_act), ("q_ref", n_act),
                                                          ("dq_ref", n_act)))  # fmt: skip
    J = ca.MX.sym("J", n_act, n_pose)
    F = ca.DM(K) * (q_ref - q)
    if D.any():
        F = F + ca.DM(D) * dq_ref
        G = ca.diag(ca.DM(S)) @ ca.inv(J)
        dT = ca.solve(ca.MX.eye(n_pose) + G @ ca.diag(ca.DM(D)) @ J, G @ F)
        F = F - ca.DM(D) * (J @ dT)
    else:
        dT = ca.DM(S) * ca.solve(J, F)
    T_new = T + dT * cfg.dt
    q_new, J_new = kin(T_new)
    return ca.Function("pkpmp_step", [T, q, J, q_ref, dq_ref], [T_new, q_new, J_new, F, dT],
                       ["T", "q", "J", "q_ref", "dq_ref"], ["T_next", "q_next", "J_next", "F", "dT"])  # fmt: skip
