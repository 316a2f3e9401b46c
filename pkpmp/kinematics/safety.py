"""Safety margins of a pose: passive joints, ball-joint cones, collisions, singularities, drive efforts.

A :class:`SafetyModel` turns a robot's limits (:attr:`pkpmp.robot.Robot.limits`) into **constraints**, each a
margin that is ``>= 0`` where the pose is safe, in the constraint's unit (rad, m, N, or a conditioning ratio),
and evaluates them for a batch of task poses, by one of two paths:

- the **closed form** (a pose-chain platform whose legs are base universal joint, slider, ball at the platform:
  every U-P-S hexapod and linear Delta): torch throughout, batched, differentiable (autograd gives the field's
  gradient). The universal joint's two angles are Paden-Kahan subproblem 2 (two rotations about intersecting
  axes taking the slider's zero direction to the leg's direction; the branch of home), the ball joint's tilt is
  the angle between the leg in the platform frame and its mounting axis, legs are capsules from pivot to anchor,
  the base and platform plates are rims and spokes of capsules through the pivots and anchors;
- the **Pinocchio path** (any mechanism): the full configuration of each pose by Newton
  (:class:`~pkpmp.kinematics.pinocchio_backend.PinocchioKinematics`), every passive joint's value, each ball
  joint's tilt from the bodies' rotations, the description's own ``<collision>`` geometry where it has some
  (:func:`~pkpmp.robot.collision.read_collision_geometry`; distances by coal) and capsules generated for the
  other bodies (each body from its joint to its child joints and closure frames; a slider's rod back to the
  joint before it), the conditioning of ``J_inv`` and of the closure Jacobian in the unactuated joints; numpy
  per pose, gradients by central differences. It is the reference of the closed form in the tests, and the
  path of every robot whose description has collision geometry of its own (the closed form knows capsules).

The barrier potential of the PMP force fields (:meth:`SafetyModel.potential`) is ``sum phi(m / d)`` over the
constraints with ``phi(s) = (1 - s)^2 / s`` for ``0 < s < 1`` (0 beyond the activation distance ``d``, smooth
there, unbounded at the limit).
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import pinocchio as pin
import torch
import torch.autograd.forward_ad as fwAD

from pkpmp.errors import KinematicsError, LimitError
from pkpmp.kinematics.arrays import NumpyOps, Ops, TorchOps
from pkpmp.kinematics.capsules import segment_distance
from pkpmp.kinematics.closed_form import ClosedFormKinematics
from pkpmp.kinematics.legs import leg_geometry
from pkpmp.kinematics.pinocchio_backend import ASSEMBLED, PinocchioKinematics
from pkpmp.mechanism.joints import body_name, joint_axis_local, joint_kind
from pkpmp.robot.collision import CollisionGeometry, read_collision_geometry
from pkpmp.robot.description import Robot
from pkpmp.robot.limits import Payload, RobotLimits

__all__ = [
    "ACTIVATION",
    "Constraint",
    "SafetyModel",
    "Violation",
    "path_violation",
    "workspace_worst",
    "poses_of_path",
    "safety_model",
    "sample_safe_workspace",
]

Array = Any
Kind = Literal["stroke", "joint", "ball", "collision", "singularity", "effort"]

#: how far from its limit each kind of field starts (the activation distance), in the constraint's unit;
#: ``effort`` is a fraction of the limit, ``singularity`` a multiple of the margin
ACTIVATION: dict[str, float] = {
    "joint_revolute": math.radians(5.0),
    "joint_prismatic": 0.005,
    "ball": math.radians(5.0),
    "collision": 0.01,
    "singularity": 1.0,
    "effort": 0.1,
}

_GRAVITY = np.array([0.0, 0.0, -9.81])
#: batches up to this many poses (CPU, float64, no gradient) are evaluated in numpy: eager torch's dispatch
#: dominates there (``benchmarks/safety.py`` times both forms)
NUMPY_BATCH = 32


@dataclass(frozen=True)
class Constraint:
    """One safety margin: ``value <= limit`` (``sign = +1``) or ``value >= limit`` (``sign = -1``).

    Attributes:
        name: what it limits (``"leg3 ball cone"``, ``"leg1_u2 upper"``, ``"clearance leg1-leg2"``...).
        kind: ``joint``, ``ball``, ``collision``, ``singularity`` or ``effort``.
        limit: the limit [unit].
        sign: see above; the margin is ``sign * (limit - value)``.
        unit: ``"rad"``, ``"m"``, ``"N"``, ``"N m"`` or ``""`` (a conditioning ratio).
        activation: the field's activation distance [unit].
        source: where the limit comes from.
    """

    name: str
    kind: Kind
    limit: float
    sign: int
    unit: str
    activation: float
    source: str

    def value(self, margin: float) -> float:
        return self.limit - self.sign * margin

    def format(self, x: float) -> str:
        if self.unit == "rad":
            return f"{math.degrees(x):.2f} deg"
        if self.unit == "m":
            return f"{x * 1e3:.2f} mm"
        return f"{x:.4g}{' ' + self.unit if self.unit else ''}"

    def describe(self, margin: float) -> str:
        """``"leg3 ball cone 68.61 deg > limit 45.00 deg"``: the value and the limit."""
        value = self.value(margin)
        if not math.isfinite(margin):
            return f"{self.name}: cannot be evaluated (the pose does not assemble)"
        op = ("<=" if self.sign > 0 else ">=") if margin >= 0 else (">" if self.sign > 0 else "<")
        return f"{self.name} {self.format(value)} {op} limit {self.format(self.limit)}"


@dataclass(frozen=True)
class Violation:
    """The first violated constraint of a trajectory: where (step, time, sample) and by how much."""

    step: int
    time: float
    sample: int
    constraint: Constraint
    margin: float

    def describe(self) -> str:
        where = f"sample {self.sample}, " if self.sample else ""
        return f"{where}step {self.step} (t = {self.time:.3f} s): {self.constraint.describe(self.margin)}"


def _phi(s: torch.Tensor) -> torch.Tensor:
    """The barrier of a normalised margin ``s = m / d``: ``(1 - s)^2 / s`` on (0, 1), 0 from 1 on, inf at and
    below 0 (NaN margins count as violated)."""
    inside = s.clamp(1e-300, 1.0)
    value = (1 - inside) ** 2 / inside
    value = torch.where(s >= 1, torch.zeros_like(s), value)
    return torch.where(s > 0, value, torch.full_like(s, torch.inf))


# ------------------------------------------------------------------------------------------------------------
# the closed form
# ------------------------------------------------------------------------------------------------------------


def _subproblem2(xp: Ops, w1: Array, w2: Array, p: Array, q: Array, branch: Array) -> tuple[Array, Array]:
    """Paden-Kahan subproblem 2: angles ``(th1, th2)`` with ``exp(w1 th1) exp(w2 th2) p = q`` for unit axes
    ``w1, w2`` through the origin and unit vectors ``p, q`` (``(..., 3)`` each); ``branch`` (+-1) picks the
    solution. A direction out of reach (``gamma^2 < 0``) takes the nearest (``gamma = 0``)."""

    def dot(a: Array, b: Array) -> Array:
        return (a * b).sum(-1)

    c12 = dot(w1, w2)
    den = c12**2 - 1
    alpha = (c12 * dot(w2, p) - dot(w1, q)) / den
    beta = (c12 * dot(w1, q) - dot(w2, p)) / den
    cross = xp.cross(w1, w2)
    g2 = (1 - alpha**2 - beta**2 - 2 * alpha * beta * c12) / dot(cross, cross)
    gamma = branch * xp.sqrt(xp.clip(g2, 0.0) + 1e-30)
    z = alpha[..., None] * w1 + beta[..., None] * w2 + gamma[..., None] * cross

    def sub1(w: Array, a: Array, b: Array) -> Array:  # the angle about w taking a to b
        a_p = a - w * dot(w, a)[..., None]
        b_p = b - w * dot(w, b)[..., None]
        return xp.atan2(dot(w, xp.cross(a_p, b_p)), dot(a_p, b_p))

    return sub1(w1, z, q), sub1(w2, p, z)


def _angle_between(xp: Ops, a: Array, b: Array) -> Array:
    """The angle between unit vectors (``atan2`` form: accurate and differentiable near 0)."""
    c = xp.cross(a, b)
    return xp.atan2(xp.sqrt((c * c).sum(-1) + 1e-30), (a * b).sum(-1))


def _polygon(points: np.ndarray) -> list[tuple[int, int]]:
    """The rim of points around their centroid (by angle in their best-fit plane): consecutive index pairs."""
    c = points.mean(0)
    _, _, vt = np.linalg.svd(points - c)
    ang = np.arctan2((points - c) @ vt[1], (points - c) @ vt[0])
    order = list(np.argsort(ang))
    return [(order[i], order[(i + 1) % len(order)]) for i in range(len(order))]


class _ClosedForm:
    """Margins of a U-P-S platform on a pose chain (module docstring), in torch or numpy."""

    def __init__(self, robot: Robot, constraints_out: list[Constraint]):
        if not robot.legs or not robot.pose_joint_ids:
            raise KinematicsError("the closed-form margins need a platform on a pose chain")
        self.robot = robot
        self.kin = ClosedFormKinematics(robot)
        self._kernel = self.kin.pose_kernel()
        self._buffers: dict = {}
        m, lim = robot.model, robot.limits
        data = m.createData()
        pin.forwardKinematics(m, data, robot.neutral_configuration())
        geos = [leg_geometry(robot, leg) for leg in robot.legs]
        ranges = {j.joint: j for j in lim.joints}
        w1s, w2s, s0s, passive_names = [], [], [], []
        for leg, geo in zip(robot.legs, geos):
            passive = [j for j in leg.joint_ids if j not in robot.actuator_joint_ids]
            act = m.getJointId(robot.actuators[leg.actuator].joint)
            if geo.kind != "length" or len(passive) != 2 or any(joint_kind(m, j) != "revolute" for j in passive):
                raise KinematicsError(f"leg {leg.closure.name!r} is not universal joint + slider + ball")
            if leg.joint_ids.index(act) != 2 or not self.kin._plain_length:
                raise KinematicsError(
                    f"leg {leg.closure.name!r}: not a universal joint then a slider measuring the length"
                )
            w1s.append(data.oMi[passive[0]].rotation @ joint_axis_local(m, passive[0]))
            w2s.append(data.oMi[passive[1]].rotation @ joint_axis_local(m, passive[1]))
            s0s.append(data.oMi[act].rotation @ joint_axis_local(m, act))
            passive_names += [m.names[j] for j in passive]
        self._np: dict[str, np.ndarray] = {
            "w1": np.array(w1s),
            "w2": np.array(w2s),
            "s0": np.array(s0s),
            "anchor": np.stack([g.anchor for g in geos]),
            "pivot": np.stack([g.pivot for g in geos]),
        }
        n = len(geos)
        home = np.asarray(robot.home_pose, dtype=float)[None]
        R_home, P_home, u_home = self._geometry(NumpyOps, home, self._np)
        R_home, P_home, u_home = (np.eye(3) if R_home is None else R_home[0]), P_home[0], u_home[0]
        # the branch of each universal joint: the one whose angles at home are nearest zero (the URDF's zero)
        b = self._np
        self._np["branch"] = np.array([
            min((1.0, -1.0), key=lambda sgn: float(sum(abs(x) for x in _subproblem2(
                NumpyOps, b["w1"][i], b["w2"][i], b["s0"][i], u_home[i], np.array(sgn)))))
            for i in range(n)
        ])  # fmt: skip
        # passive joints: both angles of every universal joint, lower and upper where limited
        self.joint_rows: list[tuple[int, int, int]] = []  # (leg, which angle, sign)
        limits = []
        for k, name in enumerate(passive_names):
            r = ranges[name]
            for bound, sign, side in ((r.upper, 1, "upper"), (r.lower, -1, "lower")):
                if math.isfinite(bound):
                    self.joint_rows.append((k // 2, k % 2, sign))
                    limits.append(bound)
                    constraints_out.append(
                        Constraint(
                            f"{name} {side}", "joint", bound, sign, "rad", ACTIVATION["joint_revolute"], r.source
                        )
                    )
        self._joint_index = (
            [lg for lg, _, _ in self.joint_rows],
            [w for _, w, _ in self.joint_rows],
        )
        self._np["joint_sign"] = np.array([sg for _, _, sg in self.joint_rows], dtype=float)
        self._np["joint_limit"] = np.array(limits)
        _stroke_constraints(robot, constraints_out)
        self._np["stroke_lo"], self._np["stroke_hi"] = robot.stroke_lower, robot.stroke_upper
        # ball cones: the leg direction in the platform frame against the mounting axis
        axes, cones = [], []
        for i, leg in enumerate(robot.legs):
            cone = lim.ball(leg.closure.name)
            anchor_R = m.frames[leg.anchor_frame_id].placement.rotation  # the anchor frame in the platform frame
            axes.append(R_home.T @ u_home[i] if cone.axis is None else anchor_R @ np.array(cone.axis))
            cones.append(cone.half_angle)
            constraints_out.append(
                Constraint(
                    f"{leg.closure.name} ball cone", "ball", cone.half_angle, 1, "rad", ACTIVATION["ball"], cone.source
                )  # fmt: skip
            )
        self._np["cone"], self._np["cone_angle"] = np.array(axes), np.array(cones)
        # capsules: the legs; the plates as polygons through the anchors and through the pivots
        col = lim.collision
        self.radius, self.plate = col.radius, col.plate
        B = self._np["pivot"]
        self.leg_pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
        rim_platform, rim_base = _polygon(P_home), _polygon(B)
        self._pair_index = ([i for i, _ in self.leg_pairs], [j for _, j in self.leg_pairs])
        self._rim_platform = ([i for i, _ in rim_platform], [j for _, j in rim_platform])
        self._rim_base = ([i for i, _ in rim_base], [j for _, j in rim_base])
        # the base's normal pointing to the platform at home; the platform's (from its rim order) to the base
        (i0, j0), (i1, j1) = rim_base[0], rim_base[1]
        nb = np.cross(B[j0] - B[i0], B[j1] - B[i1])
        nb /= np.linalg.norm(nb)
        self._np["base_normal"] = nb if nb @ (P_home.mean(0) - B.mean(0)) > 0 else -nb
        (i0, j0), (i1, j1) = rim_platform[0], rim_platform[1]
        npf = -np.cross(P_home[j0] - P_home[i0], P_home[j1] - P_home[i1])
        self._np["platform_flip"] = np.array(1.0 if npf @ (B.mean(0) - P_home.mean(0)) > 0 else -1.0)
        names = [f"clearance {robot.legs[i].closure.name}-{robot.legs[j].closure.name}" for i, j in self.leg_pairs]
        names.append("clearance platform-base")
        # pairs within the clearance at home (legs sharing a joint) touch by design: not checked
        d_home = self._clearances(NumpyOps, self._np, P_home[None])[0]
        self.dropped = [nm for nm, d in zip(names, d_home) if d < col.clearance]
        self._keep_index = [k for k, d in enumerate(d_home) if d >= col.clearance]
        constraints_out.extend(
            Constraint(names[k], "collision", col.clearance, -1, "m", ACTIVATION["collision"], col.source)
            for k in self._keep_index
        )
        constraints_out.append(_actuator_singularity(lim))
        self._np["column_scale"] = np.where(robot.angular_coordinates, 1.0 / robot.characteristic_length, 1.0)
        self.payload = lim.payload
        self.effort_rows = _effort_constraints(robot, constraints_out)
        self._np["effort"] = np.array([d.effort if math.isfinite(d.effort) else 0.0 for d in lim.drives])

    def _buf(self, ref: torch.Tensor) -> dict[str, torch.Tensor]:
        key = (ref.dtype, ref.device)
        if key not in self._buffers:
            self._buffers[key] = {
                k: torch.as_tensor(v, dtype=ref.dtype, device=ref.device) for k, v in self._np.items()
            }
        return self._buffers[key]

    def _geometry(self, xp: Ops, pose: Array, b: dict[str, Array]) -> tuple[Array, Array, Array]:
        """Rotation ``R``, anchors in the base ``P (..., n, 3)`` and unit leg directions ``u`` at ``pose``."""
        R = xp.rotation(pose[..., 3:]) if pose.shape[-1] == 6 else None
        P = (b["anchor"] @ R.swapaxes(-1, -2) if R is not None else b["anchor"]) + pose[..., None, :3]
        v = P - b["pivot"]
        return R, P, v / xp.sqrt((v * v).sum(-1))[..., None]

    def _clearances(self, xp: Ops, b: dict[str, Array], P: Array) -> Array:
        """Leg-leg and platform-base clearances (surface to surface) at anchors ``P``."""
        B = b["pivot"]
        i, j = self._pair_index
        legs = segment_distance(B[i], P[..., i, :], B[j], P[..., j, :], xp) - 2 * self.radius
        # plates: convex polygons through the anchors and the pivots, thickened by the plate half-thickness;
        # their distance is the smallest of edge-edge distances and vertex-face heights (signed: a vertex
        # through the other plate is a penetration) where the vertex projects inside the other polygon
        n_base = b["base_normal"]
        # a lower bound first: every point of the platform polygon is at least as high above the base plane as
        # its lowest vertex, and at least that far from the base polygon; beyond the activation distance that
        # bound is the margin reported (safe, no field), nearer the exact polygon distance
        lowest = xp.amin(((P - xp.mean(B, -2)) * n_base).sum(-1), -1)
        far = 2 * self.plate + self.robot.limits.collision.clearance + ACTIVATION["collision"]
        if bool((lowest >= far).all()):
            return xp.cat([legs, lowest[..., None] - 2 * self.plate])
        rp_a, rp_b = self._rim_platform
        rb_a, rb_b = self._rim_base
        edges = segment_distance(P[..., rp_a, None, :], P[..., rp_b, None, :], B[None, rb_a], B[None, rb_b], xp)
        h_p = _face_heights(xp, P, B, n_base, rb_a, rb_b)
        n_plat = xp.cross(P[..., rp_b[0], :] - P[..., rp_a[0], :], P[..., rp_b[1], :] - P[..., rp_a[1], :])
        n_plat = -n_plat / xp.sqrt((n_plat * n_plat).sum(-1))[..., None] * b["platform_flip"]
        h_b = _face_heights(xp, xp.broadcast_to(B, P.shape), P, n_plat, rp_a, rp_b)
        plates = xp.minimum(xp.amin(edges.reshape(*edges.shape[:-2], -1), -1), xp.minimum(h_p, h_b))
        # through the base: the platform's centre on the far side of the base plane is a penetration
        below = ((xp.mean(P, -2) - xp.mean(B, -2)) * n_base).sum(-1)[..., 0]
        plates = xp.where(below < 0, below, plates) - 2 * self.plate
        return xp.cat([legs, plates[..., None]])

    def _kinematics(self, xp: Ops, pose: Array) -> tuple[Array, Array]:
        """``q_a`` and ``J_inv`` of the closed form (the body schema itself, or its one-pose numpy kernel)."""
        if xp is TorchOps:
            return self.kin.q_a_and_J_inv(pose)
        flat = pose.reshape(-1, pose.shape[-1])
        qs, Js = zip(*(self._kernel(T) for T in flat))
        n_act = len(self.robot.actuators)
        return np.stack(qs).reshape(*pose.shape[:-1], n_act), np.stack(Js).reshape(*pose.shape[:-1], n_act, -1)

    def margins(self, pose: Array, xp: Ops = TorchOps) -> Array:
        """``(..., n_constraints)`` margins: torch (differentiable, any batch) or numpy (``xp=NumpyOps``)."""
        b = self._buf(pose) if xp is TorchOps else self._np
        R, P, u = self._geometry(xp, pose, b)
        th1, th2 = _subproblem2(xp, b["w1"], b["w2"], b["s0"], u, b["branch"])
        out = []
        if self.joint_rows:
            leg, which = self._joint_index
            vals = xp.stack([th1, th2])[..., leg, which]
            out.append(b["joint_sign"] * (b["joint_limit"] - vals))
        q_a, J = self._kinematics(xp, pose)
        out.append(xp.cat([b["stroke_hi"] - q_a, q_a - b["stroke_lo"]]))
        u_platform = (u[..., None, :] @ R[..., None, :, :])[..., 0, :] if R is not None else u  # R^T u
        out.append(b["cone_angle"] - _angle_between(xp, u_platform, b["cone"]))
        clear = self._clearances(xp, b, P)[..., self._keep_index]
        out.append(clear - self.robot.limits.collision.clearance)
        out.append((_conditioning(xp, J, b["column_scale"]) - self.robot.limits.singularity.actuator)[..., None])
        if self.effort_rows:
            tau = _static_efforts(xp, pose, J, self.payload, R)
            out.append((b["effort"] - abs(tau))[..., self.effort_rows])
        return xp.cat(out)


def _actuator_singularity(lim: RobotLimits) -> Constraint:
    """The conditioning of ``J_inv`` against its margin."""
    sing = lim.singularity
    act = ACTIVATION["singularity"] * sing.actuator
    return Constraint(
        "actuator singularity (J_inv conditioning)", "singularity", sing.actuator, -1, "", act, sing.source
    )


def _effort_constraints(robot: Robot, out: list[Constraint]) -> list[int]:
    """Each actuator's effort limit, where given and a payload is declared; returns their actuator indices."""
    lim = robot.limits
    if lim.payload is None:
        return []
    rows = [i for i, d in enumerate(lim.drives) if math.isfinite(d.effort)]
    for i in rows:
        a, e = robot.actuators[i], lim.drives[i].effort
        unit = "N" if a.kind == "prismatic" else "N m"
        out.append(
            Constraint(f"{a.joint} effort", "effort", e, 1, unit, ACTIVATION["effort"] * e, lim.drives[i].source)
        )
    return rows


def _stroke_constraints(robot: Robot, out: list[Constraint]) -> None:
    """Each actuator's stroke, upper ends first then lower ends (the order of the margins)."""
    for side, sign in (("upper", 1), ("lower", -1)):
        for a in robot.actuators:
            unit = "m" if a.kind == "prismatic" else "rad"
            act = ACTIVATION["joint_prismatic" if a.kind == "prismatic" else "joint_revolute"]
            bound = a.upper if sign > 0 else a.lower
            out.append(
                Constraint(
                    f"{a.joint} stroke {side}", "stroke", bound, sign, unit, act, "<actuator> of the description"
                )
            )


def _face_heights(xp: Ops, vertices: Array, face: Array, normal: Array, rim_a: list[int], rim_b: list[int]) -> Array:
    """``(...,)`` the smallest signed height above a convex polygon's plane (``normal`` side positive) of the
    ``vertices (..., n, 3)`` that project inside the polygon (``face (..., m, 3)``, rim edges ``rim_a -> rim_b``);
    ``inf`` when none does."""
    c = xp.mean(face, -2)
    h = ((vertices - c) * normal[..., None, :]).sum(-1)
    ea, eb = face[..., rim_a, :], face[..., rim_b, :]  # (..., m, 3)
    side = (xp.cross((eb - ea)[..., None, :, :], vertices[..., :, None, :] - ea[..., None, :, :])
            * normal[..., None, None, :]).sum(-1)  # fmt: skip
    inside = (side >= 0).all(-1) | (side <= 0).all(-1)
    return xp.amin(xp.where(inside, h, xp.full_like(h, np.inf)), -1)


def _conditioning(xp: Ops, J: Array, column_scale: Array) -> Array:
    """``sigma_min / sigma_max`` of ``J_inv`` with rotation columns divided by the characteristic length (the
    array form of :func:`pkpmp.mechanism.linalg.inverse_condition_number`)."""
    s = xp.svdvals(J * column_scale)
    return s[..., -1] / s[..., 0]


def _static_efforts(xp: Ops, pose: Array, J: Array, payload: Payload | None, R: Array | None) -> Array:
    """Actuator forces holding the payload still: ``J_inv^T tau = dV/dT`` with ``V = -F . x_com``, ``F = m g +
    f_ext``: ``dV/dt = -F`` and ``dV/d(rpy) = -E^T (R c x F)`` (``omega = E d(rpy)``, ``d(R c) = omega x R c``)."""
    assert payload is not None
    F = payload.mass * _GRAVITY + np.array(payload.force)
    if xp is TorchOps:
        F = torch.as_tensor(F, dtype=pose.dtype, device=pose.device)
    grad = [xp.broadcast_to(-F, (*pose.shape[:-1], 3))]
    if R is not None:
        com = np.array(payload.com)
        rc = R @ (torch.as_tensor(com, dtype=pose.dtype, device=pose.device) if xp is TorchOps else com)
        E = xp.euler_rate(pose[..., 3:])
        grad.append(-(E.swapaxes(-1, -2) @ xp.cross(rc, F)[..., None])[..., 0])
    dV = xp.cat(grad)
    return xp.solve(J.swapaxes(-1, -2), dV[..., None])[..., 0]


# ------------------------------------------------------------------------------------------------------------
# the Pinocchio path
# ------------------------------------------------------------------------------------------------------------

#: a point fixed in a body: (joint id of the body, position in the joint frame)
_Point = tuple[int, np.ndarray]


def _frame_with_z(z: np.ndarray) -> np.ndarray:
    """A rotation whose third column is the unit vector ``z`` (coal's capsules lie along their ``z`` axis)."""
    x = np.cross(z, [1.0, 0.0, 0.0])
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


class _PinocchioPath:
    """Margins of any mechanism from its full configuration (module docstring); numpy, one pose at a time."""

    def __init__(self, robot: Robot, constraints_out: list[Constraint], geometry: CollisionGeometry):
        self.robot = robot
        self.kin = PinocchioKinematics(robot)
        self.mech = self.kin.mech
        m, d, lim = robot.model, self.kin.data, robot.limits
        self.mech.update(robot.home_q)
        home_q = robot.home_q
        # passive one-DoF joints
        self.joint_rows: list[tuple[int, bool, int, float]] = []  # (idx_q, continuous, sign, limit)
        for jr in lim.joints:
            jid = m.getJointId(jr.joint)
            continuous = m.joints[jid].nq == 2
            unit = "rad" if jr.kind == "revolute" else "m"
            act = ACTIVATION["joint_revolute" if jr.kind == "revolute" else "joint_prismatic"]
            for bound, sign, side in ((jr.upper, 1, "upper"), (jr.lower, -1, "lower")):
                if math.isfinite(bound):
                    self.joint_rows.append((m.joints[jid].idx_q, continuous, sign, bound))
                    constraints_out.append(Constraint(f"{jr.joint} {side}", "joint", bound, sign, unit, act, jr.source))
        _stroke_constraints(robot, constraints_out)
        # ball joints: (leg-side body, housing body, stud axis in the leg body, housing axis in the housing body, cone)
        self.balls: list[tuple[int, int, np.ndarray, np.ndarray, float]] = []
        for c in robot.closures:
            if c.kind != "3d":
                continue
            fa, fb = robot.frame_id(c.frame_a), robot.frame_id(c.frame_b)
            leg, house = m.frames[fa].parentJoint, m.frames[fb].parentJoint
            centre = d.oMf[fa].translation
            self._add_ball(c.name, leg, house, centre, m.frames[fb].placement.rotation, constraints_out)
        for jid in robot.passive_joint_ids:
            if joint_kind(m, jid) == "spherical":
                self._add_ball(
                    m.names[jid], jid, int(m.parents[jid]), d.oMi[jid].translation, np.eye(3), constraints_out
                )
        # the description's collision objects, capsules for the other bodies, and the pairs of bodies checked
        col = lim.collision
        self.radius = col.radius
        #: (joint, placement in the joint frame, coal shape) of each of the description's collision objects
        self.objects = [(o.parentJoint, o.placement, o.geometry) for o in geometry.model.geometryObjects]
        described = {j for j, _, _ in self.objects}
        self.capsules = [c for c in self._capsules() if c[0] not in described]
        owners = sorted({o for o, _, _ in self.capsules} | described)
        adjacent = self._adjacent(owners)
        pairs = [(a, b) for i, a in enumerate(owners) for b in owners[i + 1 :] if b not in adjacent[a]]
        self.pair_capsules: list[tuple[list[int], list[int]]] = []
        self.pair_objects: list[tuple[list[int], list[int]]] = []
        for a, b in pairs:
            caps = [[k for k, (o, _, _) in enumerate(self.capsules) if o == x] for x in (a, b)]
            objs = [[k for k, (o, _, _) in enumerate(self.objects) if o == x] for x in (a, b)]
            self.pair_capsules.append((caps[0], caps[1]))
            self.pair_objects.append((objs[0], objs[1]))
        seg = self._segments(d)
        self._flatten_pairs()
        d_home = self._pair_clearances(seg)
        self.dropped = [f"{body_name(m, a)}-{body_name(m, b)}" for (a, b), x in zip(pairs, d_home) if x < col.clearance]
        keep = [k for k, x in enumerate(d_home) if x >= col.clearance]
        self.pair_capsules = [self.pair_capsules[k] for k in keep]
        self.pair_objects = [self.pair_objects[k] for k in keep]
        self._flatten_pairs()
        for k in keep:
            a, b = pairs[k]
            constraints_out.append(
                Constraint(
                    f"clearance {body_name(m, a)}-{body_name(m, b)}",
                    "collision",
                    col.clearance,
                    -1,
                    "m",
                    ACTIVATION["collision"],
                    col.source,
                )  # fmt: skip
            )
        constraints_out.append(_actuator_singularity(lim))
        sing = lim.singularity
        constraints_out.append(
            Constraint(
                "parallel singularity (closure Jacobian conditioning / home's)",
                "singularity",
                sing.parallel,
                -1,
                "",
                ACTIVATION["singularity"] * sing.parallel,
                sing.source,
            )  # fmt: skip
        )
        free = list(self.mech.free_v)
        self.unactuated = [k for k, v in enumerate(free) if v not in set(self.mech.act_v)]
        # the closure Jacobian's rank in the unactuated joints at home: its smallest significant singular value
        # is the one that vanishes at a parallel singularity (idle motions, a leg spinning, are zero at home too)
        s_home = np.linalg.svd(self.mech.jacobians(home_q)[0][:, self.unactuated], compute_uv=False)
        self.rank = int((s_home > 1e-9 * s_home[0]).sum()) if len(s_home) and s_home[0] > 0 else 0
        self.parallel_home = 1.0
        self.parallel_home = self._parallel_conditioning(self.mech.jacobians(home_q)[0]) or 1.0
        self.payload = lim.payload
        self.effort = np.array([x.effort for x in lim.drives])
        self.effort_rows = _effort_constraints(robot, constraints_out)
        self.n = len(constraints_out)
        self._last_q = home_q.copy()
        self.mech.update(home_q)

    def _add_ball(
        self, name: str, leg: int, house: int, centre: np.ndarray, housing_R: np.ndarray, out: list[Constraint]
    ) -> None:
        m, d = self.robot.model, self.kin.data
        direction = None
        for j in reversed(list(m.supports[leg])):  # up the chain: the first joint origin away from the centre
            v = d.oMi[j].translation - centre
            if np.linalg.norm(v) > 1e-6:
                direction = v / np.linalg.norm(v)
                break
        if direction is None:
            direction = d.oMi[leg].rotation[:, 2]
        stud = d.oMi[leg].rotation.T @ direction
        cone = self.robot.limits.ball(name)
        R_house = d.oMi[house].rotation
        axis = R_house.T @ direction if cone.axis is None else housing_R @ np.array(cone.axis)
        self.balls.append((leg, house, stud, axis, cone.half_angle))
        out.append(Constraint(f"{name} ball cone", "ball", cone.half_angle, 1, "rad", ACTIVATION["ball"], cone.source))

    def _capsules(self) -> list[tuple[int, _Point, _Point]]:
        """Capsules ``(owner body, end, end)``: each body from its joint to its child joints and closure frames,
        a slider's rod back to the joint before it; bodies of a virtual pose chain have none (but the platform)."""
        r, m = self.robot, self.robot.model
        virtual = set(r.pose_joint_ids)
        platform_body = m.frames[r.frame_id(r.platform)].parentJoint
        closure_frames = {r.frame_id(f) for c in r.closures for f in (c.frame_a, c.frame_b)}
        out: list[tuple[int, _Point, _Point]] = []
        origin = np.zeros(3)
        for j in range(m.njoints):
            if j in virtual and j != platform_body:
                continue
            points = [m.jointPlacements[c].translation.copy() for c in range(1, m.njoints)
                      if m.parents[c] == j and c not in virtual]  # fmt: skip
            points += [m.frames[f].placement.translation.copy() for f in closure_frames if m.frames[f].parentJoint == j]
            for p in points:
                if np.linalg.norm(p) > 1e-4:
                    out.append((j, (j, origin), (j, p)))
            if j and joint_kind(m, j) == "prismatic":
                out.append((j, (j, origin), (int(m.parents[j]), m.jointPlacements[j].translation.copy())))
        return out

    def _adjacent(self, owners: list[int]) -> dict[int, set[int]]:
        """Bodies that touch by design: joined by a joint (through bodies without capsules) or by a closure."""
        r, m = self.robot, self.robot.model
        virtual = set(r.pose_joint_ids)
        edges: dict[int, set[int]] = {j: set() for j in range(m.njoints)}
        for j in range(1, m.njoints):
            if j in virtual or m.parents[j] in virtual:
                continue
            edges[j].add(int(m.parents[j]))
            edges[int(m.parents[j])].add(j)
        for c in r.closures:
            a, b = (m.frames[r.frame_id(f)].parentJoint for f in (c.frame_a, c.frame_b))
            edges[a].add(b)
            edges[b].add(a)
        has = set(owners)
        out = {}
        for o in owners:
            seen, stack, near = {o}, [o], set()
            while stack:
                for n in edges[stack.pop()]:
                    if n in seen:
                        continue
                    seen.add(n)
                    if n in has:
                        near.add(n)
                    else:
                        stack.append(n)
            out[o] = near
        return out

    def _segments(self, d: pin.Data) -> np.ndarray:
        seg = np.empty((len(self.capsules), 2, 3))
        for k, (_, (ja, pa), (jb, pb)) in enumerate(self.capsules):
            seg[k, 0] = d.oMi[ja].act(pa)
            seg[k, 1] = d.oMi[jb].act(pb)
        return seg

    def _parallel_conditioning(self, Jc: np.ndarray) -> float:
        """``sigma_r / sigma_1`` of the closure Jacobian in the unactuated joints (``r``: its rank at home)."""
        if self.rank == 0:
            return 1.0
        sv = np.linalg.svd(Jc[:, self.unactuated], compute_uv=False)
        return float(sv[self.rank - 1] / sv[0])

    def _flatten_pairs(self) -> None:
        """Every capsule pair of the checked body pairs in one list (one distance call), with the start of
        each body pair's run for ``np.minimum.reduceat`` (body pairs with capsules on both sides only)."""
        ia: list[int] = []
        ib: list[int] = []
        starts: list[int] = []
        self._capsule_pairs = [k for k, (ca, cb) in enumerate(self.pair_capsules) if ca and cb]
        for k in self._capsule_pairs:
            ca, cb = self.pair_capsules[k]
            starts.append(len(ia))
            for x in ca:
                for y in cb:
                    ia.append(x)
                    ib.append(y)
        self._ia, self._ib, self._starts = np.array(ia, dtype=int), np.array(ib, dtype=int), np.array(starts, dtype=int)

    def _pair_clearances(self, seg: np.ndarray) -> np.ndarray:
        """``(pairs,)`` the clearance of each checked body pair at capsule end points ``seg`` (and, for the
        description's collision objects, at the configuration last given to ``self.mech.update``)."""
        out = np.full(len(self.pair_capsules), np.inf)
        if len(self._starts):
            a, b = seg[self._ia], seg[self._ib]
            d = segment_distance(a[:, 0], a[:, 1], b[:, 0], b[:, 1], NumpyOps)
            out[self._capsule_pairs] = np.minimum.reduceat(d, self._starts) - 2 * self.radius
        if self.objects:
            out = np.minimum(out, self._object_clearances(seg))
        return out

    def _object_clearances(self, seg: np.ndarray) -> np.ndarray:
        """``(pairs,)`` the smallest coal distance of each checked body pair involving the description's own
        collision objects (``inf`` where a pair has none): object-object and object-capsule."""
        import coal  # type: ignore[import-untyped]

        d = self.kin.data
        request, result = coal.DistanceRequest(), coal.DistanceResult()
        placed = {}

        def obj(k: int) -> tuple[Any, Any]:
            if k not in placed:
                j, placement, shape = self.objects[k]
                world = d.oMi[j] * placement
                placed[k] = (shape, coal.Transform3s(world.rotation, world.translation))
            return placed[k]

        def capsule(k: int) -> tuple[Any, Any]:
            axis = seg[k, 1] - seg[k, 0]
            length = float(np.linalg.norm(axis))
            R = _frame_with_z(axis / length if length > 0 else np.array([0.0, 0.0, 1.0]))
            return coal.Capsule(self.radius, length), coal.Transform3s(R, (seg[k, 0] + seg[k, 1]) / 2)

        out = np.full(len(self.pair_objects), np.inf)
        for p, ((oa, ob), (ca, cb)) in enumerate(zip(self.pair_objects, self.pair_capsules)):
            if not (oa or ob):
                continue
            shapes_a = [obj(k) for k in oa] + [capsule(k) for k in ca]
            shapes_b = [obj(k) for k in ob] + [capsule(k) for k in cb]
            for i, (sa, ta) in enumerate(shapes_a):
                for k, (sb, tb) in enumerate(shapes_b):
                    if i >= len(oa) and k >= len(ob):
                        continue  # capsule-capsule: by the segment distance
                    result.clear()
                    out[p] = min(out[p], coal.distance(sa, ta, sb, tb, request, result))
        return out

    def margins_q(self, q: np.ndarray) -> np.ndarray:
        """Every margin at an assembled configuration ``q``."""
        m, d, r = self.robot.model, self.kin.data, self.robot
        self.mech.update(q)
        out = []
        for idx, continuous, sign, bound in self.joint_rows:
            v = math.atan2(q[idx + 1], q[idx]) if continuous else q[idx]
            out.append(sign * (bound - v))
        q_a = self.mech.actuator_value(q)
        out += list(r.stroke_upper - q_a) + list(q_a - r.stroke_lower)
        for leg, house, stud, axis, cone in self.balls:
            v = d.oMi[house].rotation.T @ (d.oMi[leg].rotation @ stud)
            out.append(cone - math.atan2(np.linalg.norm(np.cross(v, axis)), float(v @ axis)))
        seg = self._segments(d)
        out += list(self._pair_clearances(seg) - r.limits.collision.clearance)
        Jc, Jx = self.mech.jacobians(q)
        J = self.mech.J_inv_from(np.vstack([Jc, Jx]))
        scale = np.where(r.angular_coordinates, 1.0 / r.characteristic_length, 1.0)
        s = np.linalg.svd(J * scale, compute_uv=False)
        out.append(s[-1] / s[0] - r.limits.singularity.actuator)
        out.append(self._parallel_conditioning(Jc) / self.parallel_home - r.limits.singularity.parallel)
        if self.effort_rows:
            assert self.payload is not None
            dv = self.mech.dv_dT_from(np.vstack([Jc, Jx]))
            fid = r.frame_id(r.task.frame)
            Jo = pin.getFrameJacobian(m, d, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            rc = d.oMf[fid].rotation @ np.array(self.payload.com)
            J_com = Jo[:3] - pin.skew(rc) @ Jo[3:]
            F = self.payload.mass * _GRAVITY + np.array(self.payload.force)
            dV = -(J_com @ dv).T @ F
            tau = np.linalg.lstsq(J.T, dV, rcond=None)[0]
            out += [float(self.effort[i] - abs(tau[i])) for i in self.effort_rows]
        return np.array(out)

    def assemble(self, pose: np.ndarray, seed: np.ndarray | None = None) -> np.ndarray | None:
        a = self.kin.assemble(pose, self._last_q if seed is None else seed)
        if not (a.residual < ASSEMBLED * 10):
            return None
        return a.q

    def margins(self, pose: np.ndarray) -> np.ndarray:
        """``(n_poses, n_constraints)`` margins of poses ``(n_poses, n_pose)``; NaN where a pose does not assemble."""
        out = np.full((len(pose), self.n), np.nan)
        for k, T in enumerate(pose):
            if not np.isfinite(T).all():
                continue
            q = self.assemble(T)
            if q is None:
                continue
            self._last_q = q
            out[k] = self.margins_q(q)
        return out


# ------------------------------------------------------------------------------------------------------------
# the model
# ------------------------------------------------------------------------------------------------------------


class SafetyModel:
    """Every safety constraint of a robot and their margins at task poses (module docstring).

    Args:
        robot: any loaded robot.
        path: ``"auto"`` (the closed form where it applies, else Pinocchio), ``"closed_form"`` or ``"pinocchio"``.

    Raises:
        KinematicsError: ``path="closed_form"`` for a robot that has none.
        LimitError: the home pose violates a limit (the message gives the values).
    """

    def __init__(self, robot: Robot, path: Literal["auto", "closed_form", "pinocchio"] = "auto"):
        self.robot = robot
        constraints: list[Constraint] = []
        impl: _ClosedForm | _PinocchioPath
        geometry = read_collision_geometry(robot.model, robot.urdf_xml, robot.source)
        #: the links whose collision geometry is the description's own, and what of it could not be loaded
        self.described_links, self.collision_notes = geometry.links, geometry.notes
        if geometry.links and path == "closed_form":
            raise KinematicsError(
                f"{robot.name} has collision geometry of its own (links {', '.join(geometry.links)}): the closed "
                "form knows generated capsules only; use the Pinocchio path"
            )
        if path in ("auto", "closed_form") and not geometry.links:
            try:
                impl = _ClosedForm(robot, constraints)
            except KinematicsError:
                if path == "closed_form":
                    raise
                constraints = []
                impl = _PinocchioPath(robot, constraints, geometry)
        else:
            impl = _PinocchioPath(robot, constraints, geometry)
        self._impl = impl
        self.path: Literal["closed_form", "pinocchio"] = "closed_form" if isinstance(impl, _ClosedForm) else "pinocchio"
        self.constraints: tuple[Constraint, ...] = tuple(constraints)
        self.unchecked_pairs: tuple[str, ...] = tuple(impl.dropped)
        self._activation = np.array([c.activation for c in self.constraints])
        home = self.margins(torch.as_tensor(robot.home_pose, dtype=torch.float64)[None])[0].numpy()
        bad = [c.describe(float(x)) for c, x in zip(self.constraints, home) if not x >= 0]
        if bad:
            raise LimitError(
                f"{robot.name}: the home pose violates its limits: {'; '.join(bad[:4])}"
                + (f" (and {len(bad) - 4} more)" if len(bad) > 4 else "")
                + "; fix the home or the limits (pkpmp check lists them with their sources)"
            )
        self.home_margins = home

    @property
    def activation(self) -> np.ndarray:
        """``(k,)`` each constraint's activation distance [its unit]."""
        return self._activation

    @property
    def differentiable(self) -> bool:
        """Whether :meth:`margins` is a torch function of the pose (autograd gives gradients)."""
        return self.path == "closed_form"

    def margins(self, pose: torch.Tensor) -> torch.Tensor:
        """``(..., n_constraints)`` margins of task poses ``(..., n_pose)`` (NaN where a pose does not assemble);
        differentiable on the closed-form path."""
        pose = torch.as_tensor(pose)
        if isinstance(self._impl, _ClosedForm):
            small = pose.shape[:-1].numel() <= NUMPY_BATCH and pose.device.type == "cpu" and pose.dtype == torch.float64
            if small and not pose.requires_grad and fwAD.unpack_dual(pose).tangent is None:
                return torch.from_numpy(self._impl.margins(pose.numpy(), NumpyOps))
            return self._impl.margins(pose)
        flat = pose.detach().reshape(-1, pose.shape[-1]).cpu().double().numpy()
        out = self._impl.margins(flat)
        return torch.as_tensor(out, dtype=pose.dtype, device=pose.device).reshape(*pose.shape[:-1], -1)

    def potential(self, pose: torch.Tensor) -> torch.Tensor:
        """``(...,)`` the barrier potential ``sum phi(m / d)`` (0 far from every limit, inf at or beyond one)."""
        m = self.margins(pose)
        d = torch.as_tensor(self._activation, dtype=m.dtype, device=m.device)
        s = torch.where(torch.isnan(m), torch.full_like(m, -1.0), m / d)
        return _phi(s).sum(-1)

    def active(self, margins: torch.Tensor) -> torch.Tensor:
        """``(...,)`` whether any constraint is within its activation distance (or violated)."""
        d = torch.as_tensor(self._activation, dtype=margins.dtype, device=margins.device)
        return ~(margins >= d).all(-1)

    def margins_and_jacobian(
        self, pose: torch.Tensor, method: Literal["differences", "forward"] = "differences", step: float = 1e-6
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Margins ``(b, k)`` of poses ``(b, n_pose)`` and their Jacobian ``(b, k, n_pose)`` in the task coordinates.

        ``"differences"``: central differences (``step`` in m and rad), every pose and its ``2 n_pose`` neighbours
        in one batched evaluation (on the Pinocchio path, assemblies warm-started from the pose's); about 1e-9
        relative error. ``"forward"`` (closed form only): exact, by forward-mode automatic differentiation with
        one unit tangent per coordinate (about ten times slower on the CPU; the tests' reference).
        """
        pose = torch.as_tensor(pose).detach()
        b, n = pose.shape
        eye = torch.eye(n, dtype=pose.dtype, device=pose.device)
        if method == "forward":
            if not self.differentiable:
                raise KinematicsError("forward-mode margins need the closed-form path; use method='differences'")
            with fwAD.dual_level():
                dual = fwAD.make_dual(pose.repeat_interleave(n, 0), eye.repeat(b, 1))
                out = fwAD.unpack_dual(self.margins(dual))
            m = out.primal.reshape(b, n, -1)[:, 0]
            G = out.tangent.reshape(b, n, -1).transpose(-1, -2)
            return m, G
        # each pose then its neighbours: on the Pinocchio path every assembly is warm-started from the one before
        stacked = torch.cat([pose[:, None], pose[:, None] + step * eye, pose[:, None] - step * eye], 1)
        out = self.margins(stacked.reshape(-1, n)).reshape(b, 2 * n + 1, -1)
        return out[:, 0], ((out[:, 1 : n + 1] - out[:, n + 1 :]) / (2 * step)).transpose(-1, -2)

    def potential_gradient(self, pose: torch.Tensor) -> torch.Tensor:
        """``(b, n_pose)`` gradient of :meth:`potential` in the task coordinates, by the chain rule on
        :meth:`margins_and_jacobian`: ``sum phi'(m / d) / d * grad m`` (zero where ``U`` is infinite)."""
        return self.barrier_gradient(*self.margins_and_jacobian(pose))

    def barrier_gradient(self, m: torch.Tensor, G: torch.Tensor) -> torch.Tensor:
        """The gradient of :meth:`potential` from margins ``(b, k)`` and their Jacobian ``(b, k, n)``."""
        d = torch.as_tensor(self._activation, dtype=m.dtype, device=m.device)
        s = m / d
        inside = s.clamp(1e-300, 1.0)
        dphi = torch.where((s > 0) & (s < 1), -(1 - inside) * (1 + inside) / inside**2, torch.zeros_like(s))
        g = ((dphi / d)[..., None] * G).sum(-2)
        return torch.where(torch.isfinite(g), g, torch.zeros_like(g))

    def first_violation(self, poses: torch.Tensor, time: np.ndarray | None = None) -> list[Violation | None]:
        """The first violated constraint of each trajectory of ``poses (steps + 1, B, n_pose)``, or ``None``."""
        poses = torch.as_tensor(poses)
        with torch.no_grad():
            m = self.margins(poses).cpu().numpy()  # (S, B, n)
        out: list[Violation | None] = []
        for b in range(m.shape[1]):
            bad = ~(m[:, b] >= 0)
            if not bad.any():
                out.append(None)
                continue
            step = int(np.argmax(bad.any(-1)))
            k = int(np.argmax(bad[step]))
            t = float(time[step]) if time is not None else float(step)
            out.append(Violation(step, t, b, self.constraints[k], float(m[step, b, k])))
        return out

    def worst(self, margins: np.ndarray) -> tuple[Constraint, float]:
        """The constraint with the smallest margin relative to its activation distance, and that margin."""
        rel = np.where(np.isnan(margins), -np.inf, margins / self._activation)
        k = int(np.argmin(rel))
        return self.constraints[k], float(margins[k])

    def summary(self) -> str:
        """Every limit with its source, and the margins at home (``pkpmp check``)."""
        r, lim = self.robot, self.robot.limits
        lines = [f"limits     ({self.path} path; {len(self.constraints)} constraints; margins at home)"]
        for c, m in zip(self.constraints, self.home_margins):
            lines.append(
                f"  {c.name:<44s} limit {c.format(c.limit):>12s}  margin {c.format(float(m)):>12s}  [{c.source}]"
            )
        for jr in lim.joints:
            if not jr.limited:
                lines.append(f"  {jr.joint:<44s} unlimited ({jr.source})")
        for dl in lim.drives:
            unit = "m" if r.actuators[[a.joint for a in r.actuators].index(dl.joint)].kind == "prismatic" else "rad"
            lines.append(
                f"  drive {dl.joint:<38s} velocity {dl.velocity:g} {unit}/s, acceleration {dl.acceleration:g} "
                f"{unit}/s^2, effort {dl.effort:g} [{dl.source}]"
            )
        if lim.payload:
            p = lim.payload
            lines.append(f"  payload {p.mass:g} kg at {list(p.com)} m, force {list(p.force)} N [{p.source}]")
        else:
            lines.append("  payload    none given (efforts not checked; <limits><payload> adds one)")
        if self.described_links:
            lines.append(
                f"  collision geometry: the description's <collision> on {', '.join(self.described_links)}; "
                "generated capsules elsewhere"
            )
        for note in self.collision_notes:
            lines.append(f"  note: {note}")
        for pair in self.unchecked_pairs:
            lines.append(f"  not checked: {pair} (within the clearance at home: they touch by design)")
        for note in lim.notes:
            lines.append(f"  note: {note}")
        return "\n".join(lines)


_MODELS: weakref.WeakKeyDictionary[Robot, SafetyModel] = weakref.WeakKeyDictionary()


def safety_model(robot: Robot) -> SafetyModel:
    """The robot's :class:`SafetyModel` (built once per robot and cached; the Pinocchio path is not thread-safe)."""
    if robot not in _MODELS:
        _MODELS[robot] = SafetyModel(robot)
    return _MODELS[robot]


# ------------------------------------------------------------------------------------------------------------
# trajectories of actuator coordinates (set-points, imported files)
# ------------------------------------------------------------------------------------------------------------


def poses_of_path(robot: Robot, q_a: np.ndarray, pose0: np.ndarray | None = None, iterations: int = 20) -> np.ndarray:
    """``(steps, n_pose)`` the poses of an actuator path ``(steps, n_act)``: forward kinematics by Newton on the
    robot's own inverse kinematics (``T += J_inv^+ (q - q_a(T))``), each step started from the last pose (the
    first from ``pose0``, default home). NaN from the first step that does not converge to 1e-10."""
    from pkpmp.kinematics.geometric import geometric_schema

    schema = geometric_schema(robot)
    kernel = schema.pose_kernel()  # type: ignore[attr-defined]
    T = np.array(robot.home_pose if pose0 is None else pose0, dtype=float)
    out = np.full((len(q_a), robot.n_pose), np.nan)
    for k, q in enumerate(np.asarray(q_a, dtype=float)):
        for _ in range(iterations):
            q_T, J = kernel(T)
            err = q - q_T
            if not np.isfinite(err).all():
                return out
            if np.abs(err).max() < 1e-12:
                break
            T = T + np.linalg.lstsq(J, err, rcond=None)[0]
        if not np.abs(err).max() < 1e-10:
            return out
        out[k] = T
    return out


def path_violation(robot: Robot, q_a: np.ndarray, dt: float, model: SafetyModel | None = None) -> str | None:
    """The first limit an actuator path ``(steps, n_act)`` at period ``dt`` [s] breaks, in words, or ``None``:
    every pose (by :func:`poses_of_path`) against every constraint, and every drive's velocity and
    acceleration limits (finite differences of the set-points)."""
    model = safety_model(robot) if model is None else model
    q_a = np.asarray(q_a, dtype=float)
    lim = robot.limits
    for order, name in ((1, "velocity"), (2, "acceleration")):
        if len(q_a) <= order:
            continue
        rate = np.diff(q_a, n=order, axis=0) / dt**order
        bound = np.array([getattr(d, name) for d in lim.drives])
        over = np.abs(rate) > bound
        if over.any():
            k, i = np.unravel_index(np.argmax(over), over.shape)
            a = robot.actuators[i]
            unit = f"{a.unit}/s" if order == 1 else f"{a.unit}/s^2"
            return (
                f"step {k + 1} (t = {(k + 1) * dt:.3f} s): {a.joint} {name} {abs(rate[k, i]):.4g} {unit} > "
                f"limit {bound[i]:g} {unit} [{lim.drives[i].source}]"
            )
    poses = poses_of_path(robot, q_a)
    if not np.isfinite(poses).all():
        first = int(np.argmax(~np.isfinite(poses).all(-1)))
        return f"step {first} (t = {first * dt:.3f} s): the set-points have no assembly near the previous pose"
    v = model.first_violation(torch.as_tensor(poses)[:, None], np.arange(len(poses)) * dt)[0]
    return None if v is None else v.describe()


def sample_safe_workspace(
    robot: Robot, n: int, seed: int = 0, margin: np.ndarray | float = 0.0, chunk: int = 50_000
) -> tuple[np.ndarray, float]:
    """``n`` poses drawn uniformly from the workspace box (:func:`~pkpmp.kinematics.sampling.sample_workspace`,
    ``margin`` as there) that are inside every limit of the robot (every margin >= 0), and the fraction of the
    box's draws that were. The first ``n`` draws are :func:`sample_workspace`'s with ``seed``, so a box inside
    every limit gives the same poses; the rejected are replaced by further seeded draws.

    Raises:
        LimitError: fewer than 1 % of the draws are inside the limits (the box is mostly beyond them).
    """
    from pkpmp.kinematics.sampling import sample_workspace

    model = safety_model(robot)
    kept: list[np.ndarray] = []
    have = drawn = 0
    for k in range(1000):
        poses = sample_workspace(robot, n if k == 0 else max(n - have, 1000), seed=seed + 7919 * k, margin=margin)
        drawn += len(poses)
        for start in range(0, len(poses), chunk):
            part = poses[start : start + chunk]
            with torch.no_grad():
                m = model.margins(torch.as_tensor(part)).numpy()
            ok = np.isfinite(m).all(-1) & (m >= 0).all(-1)
            kept.append(part[ok])
            have += int(ok.sum())
        if have >= n:
            return np.concatenate(kept)[:n], have / drawn
        if have < 0.01 * drawn:
            raise LimitError(
                f"{robot.name}: only {have} of {drawn} poses of the workspace box are inside every limit; shrink the "
                "workspace or check the limits (pkpmp check, pkpmp workspace)"
            )
    raise LimitError(f"{robot.name}: {n} poses inside every limit could not be drawn")  # not reached: >= 1 % per round


def workspace_worst(
    model: SafetyModel, n: int | None = None, seed: int = 0
) -> dict[str, tuple[Constraint, float, np.ndarray, int]]:
    """The worst margin of each kind of constraint over the robot's workspace box (its corners and ``n`` seeded
    samples; default 2000 on the closed form, 100 on the Pinocchio path): ``kind -> (constraint, margin, pose,
    poses checked)``; a negative margin means part of the box is beyond that limit."""
    from pkpmp.mechanism.sampling import box_corners, sample_box

    r = model.robot
    n = (2000 if model.differentiable else 100) if n is None else n
    lo, hi = r.workspace_lower, r.workspace_upper
    corners = box_corners(lo, hi) if r.n_pose <= 6 else np.zeros((0, r.n_pose))
    poses = np.concatenate([corners, sample_box(lo, hi, n, np.random.default_rng(seed))])
    with torch.no_grad():
        m = model.margins(torch.as_tensor(poses)).numpy()
    out: dict[str, tuple[Constraint, float, np.ndarray, int]] = {}
    for kind in dict.fromkeys(c.kind for c in model.constraints):
        cols = [k for k, c in enumerate(model.constraints) if c.kind == kind]
        sub = np.where(np.isnan(m[:, cols]), -np.inf, m[:, cols])
        i, j = np.unravel_index(np.argmin(sub), sub.shape)
        out[kind] = (model.constraints[cols[j]], float(m[i, cols[j]]), poses[i], len(poses))
    return out
