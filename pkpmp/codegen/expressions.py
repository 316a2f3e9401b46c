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

from dataclasses import dataclass
from typing import Any

import numpy as np

from pkpmp.errors import ConfigError, KinematicsError
from pkpmp.kinematics.closed_form import ClosedFormKinematics
from pkpmp.pmp.engine import PMPConfig
from pkpmp.robot.description import Robot

__all__ = ["BLAS", "Kinematics", "kinematics_function", "per_axis", "step_function"]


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


#: the BLAS a learned schema's matrix products may call instead of CasADi's own loops (CasADi 3.8's plugins that
#: code-generate: ``blasfeo`` emits ``blasfeo_blas_dgemm`` calls, linked with the ``libblasfeo`` CasADi ships)
BLAS = ("blasfeo",)


def _mlp_forward(params: list[tuple[Any, Any]], samples: list[tuple[Any, Any]], blas: str | None) -> list:
    """pkpmp's MLP (:func:`pkpmp.learn.models.mlp`: linear layers, SiLU between them) with its Jacobian in forward
    mode, for several inputs at once: each sample is a value row ``(1, n_in)`` and its tangent rows ``(k, n_in)``
    (the input's derivative by the ``k`` pose coordinates, transposed). All rows go through each layer as one
    product ``rows @ W^T`` -- activations as rows, so CasADi's dense product (``casadi_mtimes_dense``: its inner
    loop runs down the first factor's columns) strides over the few rows, not down the 256-long columns of ``W``;
    ``blas`` calls that BLAS for the products instead. The weights are constants (float64 of the float32 weights).
    Returns each sample's output row and tangent rows."""
    import casadi as ca

    for i, (W, b) in enumerate(params):
        Wt = ca.DM(W.detach().double().numpy().T)
        bias = ca.DM(b.detach().double().numpy()).T
        rows = ca.vertcat(*[ca.vertcat(v, t) for v, t in samples])
        Y = ca.mtimes(rows, Wt, blas) if blas else rows @ Wt
        out, r = [], 0
        for _, t in samples:
            k = t.shape[0]
            z, dz = Y[r, :] + bias, Y[r + 1 : r + 1 + k, :]
            r += 1 + k
            if i < len(params) - 1:  # SiLU: z sigmoid(z), its derivative sigmoid(z) (1 + z (1 - sigmoid(z)))
                sig = 1 / (1 + ca.exp(-z))
                z, dz = z * sig, dz * ca.repmat(sig * (1 + z * (1 - sig)), k, 1)
            out.append((z, dz))
        samples = out
    return samples


def _softplus(z: Any) -> tuple[Any, Any]:
    """torch's Softplus (beta 1, threshold 20): ``log1p(exp(z))``, ``z`` itself above 20; and its derivative."""
    import casadi as ca

    return ca.if_else(z > 20, z, ca.log1p(ca.exp(z))), ca.if_else(z > 20, 1, 1 / (1 + ca.exp(-z)))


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


def _learned(schema: Any, T: Any, blas: str | None) -> tuple[Any, Any]:
    """``q_a(T)`` and ``J_inv(T)`` of a learned schema, its own layers and weights (float64 arithmetic on its
    float32 weights), ``J_inv`` by forward mode through the layers (:func:`_mlp_forward`) and CasADi's
    differentiation of the transform layer."""
    import casadi as ca

    from pkpmp.learn.models import ANNSchema, LegwiseSchema, PINNSchema, mlp_params

    def buf(name: str) -> Any:
        return ca.DM(getattr(schema, name).detach().double().numpy())

    params = mlp_params(schema.net)
    n_pose = T.shape[0]
    if type(schema) is ANNSchema:  # the paper's variants (raw inputs) differ: refused below
        scale = 2 / buf("pose_span")
        x = scale * (T - buf("pose_lo")) - 1
        ((z, dz),) = _mlp_forward(params, [(x.T, ca.diag(scale))], blas)
        half = 0.5 * buf("q_span")
        return buf("q_lo") + half * (1 + z.T), ca.diag(half) @ dz.T
    if type(schema) is PINNSchema:
        P = ca.vertcat(*_transform_layer(schema.transform, T))
        inv_std = 1 / buf("p_std")
        x = (P - buf("p_mean")) * inv_std
        dx = ca.diag(inv_std) @ ca.jacobian(P, T)
        ((z, dz),) = _mlp_forward(params, [(x.T, dx.T)], blas)
        sp, dsp = _softplus(z.T)
        return buf("q_base") + buf("q_span") * sp, ca.diag(buf("q_span") * dsp) @ dz.T
    if type(schema) is LegwiseSchema:  # one network for every leg: its local anchor vector and a one-hot identity
        anchors = _transform_layer(schema.transform, T)
        mount_R, mount_p = (getattr(schema, n).detach().double().numpy() for n in ("mount_R", "mount_p"))
        inv_std, mean = 1 / buf("v_std"), buf("v_mean")
        leg_id = schema.leg_id.detach().double().numpy()
        samples = []
        for i, P_i in enumerate(anchors):
            v = ca.DM(mount_R[i].T) @ (P_i - ca.DM(mount_p[i]))  # R_i^T (P_i - p_i)
            x = ca.vertcat((v - mean) * inv_std, ca.DM(leg_id[i]))
            dv = ca.diag(inv_std) @ ca.jacobian(v, T)
            samples.append((x.T, ca.vertcat(dv, ca.DM.zeros(len(leg_id[i]), n_pose)).T))
        out = _mlp_forward(params, samples, blas)
        z = ca.vertcat(*[z_i for z_i, _ in out])
        dz = ca.horzcat(*[dz_i for _, dz_i in out]).T  # (n, n_pose)
        sp, dsp = _softplus(z)
        return buf("q_base") + buf("q_span") * sp, ca.diag(buf("q_span") * dsp) @ dz
    raise ConfigError(f"pkpmp export c carries the closed form and the ann, pinn and legwise schemas; not "
                      f"{schema.kind}")  # fmt: skip


@dataclass(frozen=True)
class Kinematics:
    """A robot's kinematics for the export: ``function`` is ``pkpmp_kinematics(T, Z) -> (q_a, J_inv, Z', residual)``.

    ``Z`` is the warm start the generic path carries from one call to the next (its unknowns ``u`` and their
    derivative ``du/dT``, column-major), of length ``n_aux`` and ``z_home`` at home; a closed form or a network
    ignores it (one unused entry) and returns a residual of 0. ``iterations``: the generic path's Newton
    iterations per call (0 for the others); ``unknowns``: its unknowns, named.
    """

    function: Any
    z_home: np.ndarray
    iterations: int = 0
    unknowns: tuple[str, ...] = ()

    @property
    def n_aux(self) -> int:
        return len(self.z_home)

    def predict(self, Z: Any, dT: Any) -> Any:
        """The warm start for a pose ``dT`` away (MX): ``u + du/dT dT`` for the generic path, ``Z`` otherwise."""
        if not self.iterations:
            return Z
        import casadi as ca

        n_u, n_pose = len(self.unknowns), dT.shape[0]
        dudT = ca.reshape(Z[n_u:], n_u, n_pose)
        return ca.vertcat(Z[:n_u] + dudT @ dT, Z[n_u:])


def _closed_form(robot: Robot, cf: ClosedFormKinematics, T: Any) -> Any:
    """``q_a(T)`` of the closed form (module docstring), in CasADi symbols."""
    import casadi as ca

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
    return ca.vertcat(*q)


def _generic(robot: Robot, iterations: int, name: str) -> Kinematics:
    """The closure equations and the task solved for the joints by ``iterations`` Newton iterations from the warm
    start, unrolled (CasADi's ``rootfinder`` cannot be code-generated), and ``J_inv`` by the implicit function
    theorem at the result.

    The square system is chosen at home as the Pinocchio path chooses its (:meth:`Mechanism.set_pattern`):
    independent rows of ``[closures; task - T]`` (the task's first) and as many independent unknowns (the
    actuators' first); the other joints (idle spins) stay at home, which moves no actuator and no task coordinate.
    """
    import casadi as ca

    from pkpmp.kinematics.pinocchio_backend import ASSEMBLED
    from pkpmp.kinematics.symbolic import SymbolicMechanism
    from pkpmp.mechanism.linalg import independent_rows

    mech, m, home = robot.build_mechanism(), robot.model, robot.home_q
    n_pose, n_closure = robot.n_pose, mech.n_closure_rows
    owner = {m.joints[j].idx_v + i: (j, i) for j in range(1, m.njoints) for i in range(m.joints[j].nv)}
    free_v = [int(v) for v in mech.free_v]
    T = ca.SX.sym("T", n_pose)
    wrap = np.asarray(robot.angular_coordinates, dtype=bool) & (not mech.task_joints)

    def system(values: dict[int, Any]) -> tuple[Any, SymbolicMechanism]:
        sym = SymbolicMechanism(mech, values, home)
        e = sym.task() - T
        e = ca.vertcat(*[ca.remainder(e[i], 2 * np.pi) if wrap[i] else e[i] for i in range(n_pose)])
        return ca.vertcat(sym.closure_gaps(), e), sym

    x = ca.SX.sym("x", len(free_v))
    G_all, sym = system({v: x[k] for k, v in enumerate(free_v)})
    x_home = np.array([0.0 if owner[v][0] in sym.R_ref else sym.reference_value(owner[v][0]) for v in free_v])
    A_home = np.array(ca.Function("A", [x, T], [ca.jacobian(G_all, x)])(x_home, robot.home_pose))
    act_cols = [free_v.index(int(v)) for v in mech.act_v]
    rows = independent_rows(A_home, 1e-9, first=range(n_closure, n_closure + n_pose))
    cols = independent_rows(A_home[rows].T, 1e-9, first=act_cols)
    if len(rows) != len(cols) or not set(range(n_closure, n_closure + n_pose)) <= set(rows) or not set(
            act_cols) <= set(cols):  # fmt: skip
        raise KinematicsError(f"pkpmp export c: {robot.name} has no square system of closures and task at home "
                              f"({len(rows)} independent equations, {len(cols)} unknowns)")  # fmt: skip
    u = ca.SX.sym("u", len(cols))
    G, _ = system({free_v[c]: u[k] for k, c in enumerate(cols)})
    g = ca.vertcat(*[G[r] for r in rows])
    Gu = ca.jacobian(g, u)
    newton = ca.Function("newton", [u, T], [u - ca.solve(Gu, g)])
    n_u = len(cols)
    Z = ca.SX.sym("Z", n_u * (1 + n_pose))
    uk = Z[:n_u]
    for _ in range(iterations):
        uk = newton(uk, T)
    at = ca.Function("at", [u, T], [G, Gu])
    G_k, Gu_k = at(uk, T)
    residual = ca.mmax(ca.fabs(G_k))
    rhs = np.zeros((n_u, n_pose))
    for k, r in enumerate(rows):
        if r >= n_closure:
            rhs[k, r - n_closure] = 1.0
    dudT = ca.solve(Gu_k, ca.DM(rhs))
    act_pos = [cols.index(c) for c in act_cols]
    offsets = robot.actuator_offsets
    q_a = ca.vertcat(*[uk[k] + float(o) for k, o in zip(act_pos, offsets)])
    J = ca.vertcat(*[dudT[k, :] for k in act_pos])
    function = ca.Function(name, [T, Z], [q_a, J, ca.vertcat(uk, ca.vec(dudT)), residual],
                           ["T", "Z"], ["q_a", "J_inv", "Z_next", "residual"])  # fmt: skip
    # home's warm start: the unknowns there and their derivative
    u_home = x_home[cols]
    dudT_home = np.array(ca.Function("d", [u, T], [ca.solve(Gu, ca.DM(rhs))])(u_home, robot.home_pose))
    if not float(np.abs(np.array(ca.Function("r", [u, T], [G])(u_home, robot.home_pose))).max()) < ASSEMBLED:
        raise KinematicsError(f"pkpmp export c: {robot.name}'s home configuration does not close its loops in "
                              "the CasADi equations")  # fmt: skip
    names = []
    for c in cols:
        j, i = owner[free_v[c]]
        names.append(m.names[j] + (f"[{i}]" if m.joints[j].nv > 1 else ""))
    return Kinematics(function, np.concatenate([u_home, dudT_home.ravel(order="F")]), iterations, tuple(names))


def kinematics_function(
    robot: Robot,
    schema: Any = None,
    newton_iterations: int = 3,
    blas: str | None = None,
    name: str = "pkpmp_kinematics",
) -> Kinematics:
    """The robot's kinematics as the CasADi function ``name`` (:class:`Kinematics`): its closed form where it has
    one, else the generic path (``newton_iterations`` Newton iterations on the closure equations per call), or a learned
    schema (``ann``, ``pinn``, ``legwise``) with its own layers and weights, its products by CasADi's own loops or
    the named ``blas`` (:data:`BLAS`); ``J_inv`` by CasADi's differentiation (closed form), forward mode through
    the layers (network) or the implicit function theorem (generic).

    Raises:
        KinematicsError: a mechanism whose closures and task have no square system at home.
        ConfigError: a task that is not ``x, y, z[, roll, pitch, yaw]`` (closed form, network), a schema kind the
            export does not carry, fewer than 1 Newton iteration.
    """
    import casadi as ca

    learned = schema is not None and not isinstance(schema, ClosedFormKinematics) and hasattr(schema, "net")
    if blas is not None and (blas not in BLAS or not learned):
        raise ConfigError(f"blas {blas!r}: a learned schema's products can call {', '.join(BLAS)}" if blas not in BLAS
                          else "a BLAS serves a learned schema's matrix products; this export has none")  # fmt: skip
    cf = None
    if not learned:
        try:
            cf = ClosedFormKinematics(robot)
        except KinematicsError:
            if not newton_iterations >= 1:
                raise ConfigError(f"newton_iterations must be at least 1, got {newton_iterations}") from None
            return _generic(robot, int(newton_iterations), name)
    if robot.n_pose not in (3, 6):
        raise ConfigError(f"the C export needs a task x, y, z[, roll, pitch, yaw]; {robot.name} has "
                          f"{list(robot.pose_names)}")  # fmt: skip
    # a network in MX, not SX: the layers stay matrix products (CasADi's own loops over the weight arrays in the
    # generated code), where SX would expand every multiply-add of a 256 x 256 layer into its own expression
    sym: Any = ca.MX if learned else ca.SX
    X, Z = sym.sym("T", robot.n_pose), sym.sym("Z", 1)
    if learned:
        q_x, J_x = _learned(schema, X, blas)
    else:
        assert cf is not None
        q_x = _closed_form(robot, cf, X)
        J_x = ca.jacobian(q_x, X)
    function = ca.Function(name, [X, Z], [q_x, J_x, Z, 0], ["T", "Z"],
                           ["q_a", "J_inv", "Z_next", "residual"])  # fmt: skip
    return Kinematics(function, np.zeros(1))


def step_function(robot: Robot, cfg: PMPConfig, kin: Kinematics) -> Any:
    """``casadi.Function("pkpmp_step", [T, q, J, Z, q_ref, dq_ref], [T', q', J', Z', F, dT, residual])``: one PMP
    step with ``cfg``'s gains baked in (model feedback: ``q'``, ``J'`` are the kinematics at ``T'``, from the warm
    start ``Z`` moved to ``T'``).

    Raises:
        ConfigError: a setting the export does not carry (another mapping or feedback, a time base, a robot that
            is not square); the message names it.
    """
    import casadi as ca

    n_act, n_pose = robot.n_act, robot.n_pose
    unsupported = [
        (cfg.mapping == "admittance" and cfg.admittance == "metric", "admittance 'metric' (the metric of the start "
         "pose: the export carries 'metric_updated', a numeric admittance, 'transpose' and 'dls')"),
        (cfg.reference != "min_jerk", f"reference {cfg.reference!r} (the export carries 'min_jerk')"),
        (cfg.feedback != "model", f"feedback {cfg.feedback!r} (the export carries feedback 'model'; the measured "
         "feedback of the per-period loop, pkpmp_loop_feedback)"),
        (cfg.time_base != "none", f"time base {cfg.time_base!r} (the export carries 'none')"),
        (n_act != n_pose, f"{n_act} actuators for {n_pose} task coordinates (the export needs a square robot)"),
    ]  # fmt: skip
    for bad, what in unsupported:
        if bad:
            raise ConfigError(f"pkpmp export c does not carry {what}")
    K, D = per_axis(cfg.K, n_act), per_axis(cfg.D, n_act)
    S = (1 - per_axis(cfg.B_Q, n_pose)) * per_axis(cfg.C, n_pose)
    # MX symbols: the step calls the kinematics function (SX for a closed form or the generic path, MX for a
    # network) as one node
    T, q, q_ref, dq_ref = (ca.MX.sym(s, n) for s, n in (("T", n_pose), ("q", n_act), ("q_ref", n_act),
                                                          ("dq_ref", n_act)))  # fmt: skip
    J = ca.MX.sym("J", n_act, n_pose)
    Z = ca.MX.sym("Z", kin.n_aux)
    F = ca.DM(K) * (q_ref - q)
    # the engine's _pose_rate: dT = S M F, M the map from actuator force to pose rate (J^-1 for the updated metric
    # on a square robot: a solve), with actuator damping (I + S M D J) dT = S M F and F - D J dT
    exact_inverse = cfg.mapping == "admittance" and cfg.admittance == "metric_updated"
    if exact_inverse and not D.any():
        dT = ca.DM(S) * ca.solve(J, F)
    else:
        if D.any():
            F = F + ca.DM(D) * dq_ref
        if exact_inverse:
            M = ca.inv(J)
        elif cfg.mapping == "transpose":
            M = J.T
        elif cfg.mapping == "dls":
            M = J.T @ ca.inv(J @ J.T + cfg.dls_lambda**2 * ca.DM.eye(n_act))
        else:  # a numeric admittance A: A J^T
            M = ca.diag(ca.DM(per_axis(cfg.admittance, n_pose))) @ J.T
        G = ca.diag(ca.DM(S)) @ M
        dT = G @ F
        if D.any():
            dT = ca.solve(ca.MX.eye(n_pose) + G @ ca.diag(ca.DM(D)) @ J, dT)
            F = F - ca.DM(D) * (J @ dT)
    T_new = T + dT * cfg.dt
    q_new, J_new, Z_new, residual = kin.function(T_new, kin.predict(Z, T_new - T))
    return ca.Function("pkpmp_step", [T, q, J, Z, q_ref, dq_ref], [T_new, q_new, J_new, Z_new, F, dT, residual],
                       ["T", "q", "J", "Z", "q_ref", "dq_ref"],
                       ["T_next", "q_next", "J_next", "Z_next", "F", "dT", "residual"])  # fmt: skip
