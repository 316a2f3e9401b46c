"""Cross-solver suite: closed form, Pinocchio (assembly, frames, constraints/IFT), central
differences, CasADi FK and pytorch-kinematics, on 1,000 seeded poses per bundled robot."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
import pytorch_kinematics as pk
import torch
from conftest import pinocchio_anchors
from tolerances import DIFFERENCES, FLOAT64, PK_FLOAT32_OFFSETS

from pkpmp import LimitError
from pkpmp.kinematics import ClosedFormKinematics, PinocchioKinematics, solve_fk
from pkpmp.kinematics.casadi_fk import CasadiFK
from pkpmp.kinematics.crosscheck import central_difference_jacobian
from pkpmp.kinematics.pose import euler_rate_to_angular_velocity, rotation_from_rpy


def test_closed_form_q_a_matches_pinocchio_assembly(ref):
    cf = ClosedFormKinematics(ref.robot)
    q = cf.q_a(torch.as_tensor(ref.poses)).numpy()
    np.testing.assert_allclose(q, ref.q_a, atol=FLOAT64, rtol=0)


def test_jacobian_three_ways_and_differences(ref):
    cf = ClosedFormKinematics(ref.robot)
    pkin = PinocchioKinematics(ref.robot)
    J_closed = cf.J_inv(torch.as_tensor(ref.poses)).numpy()
    J_frames = pkin.J_inv_frames(ref.q)
    np.testing.assert_allclose(J_closed, ref.J_inv, atol=FLOAT64, rtol=0)
    np.testing.assert_allclose(J_frames, ref.J_inv, atol=FLOAT64, rtol=0)
    J_fd = central_difference_jacobian(lambda x: cf.q_a(torch.as_tensor(x)).numpy(), ref.poses)
    np.testing.assert_allclose(J_fd, ref.J_inv, atol=DIFFERENCES, rtol=0)


def test_constraint_jacobian_is_derivative_of_constraint_gap(ref):
    """The Pinocchio 4 fact the IFT method rests on, checked by differences on every joint."""
    mech = PinocchioKinematics(ref.robot).mech
    q0 = ref.q[0].copy()
    mech.update(q0)
    _, Jc = mech.closure_residual()
    eps = 1e-6
    for v in range(ref.robot.model.nv):
        dv = np.zeros(ref.robot.model.nv)
        dv[v] = eps
        mech.update(pin.integrate(ref.robot.model, q0, dv))
        rp, _ = mech.closure_residual(jacobian=False)
        mech.update(pin.integrate(ref.robot.model, q0, -dv))
        rm, _ = mech.closure_residual(jacobian=False)
        np.testing.assert_allclose((rp - rm) / (2 * eps), Jc[:, v], atol=DIFFERENCES)


def test_closed_form_is_differentiable_by_autograd(ref):
    cf = ClosedFormKinematics(ref.robot)
    T = torch.as_tensor(ref.poses[:20]).requires_grad_(True)
    J_auto = torch.func.vmap(torch.func.jacrev(cf.q_a))(T.detach())
    np.testing.assert_allclose(J_auto.numpy(), ref.J_inv[:20], atol=FLOAT64)
    assert torch.autograd.gradcheck(lambda x: cf.q_a(x), (T[:3],))


def test_batching_over_leading_axes(ref):
    cf = ClosedFormKinematics(ref.robot)
    T = torch.as_tensor(ref.poses[:12]).reshape(3, 4, -1)
    q, J = cf.q_a_and_J_inv(T)
    assert q.shape == (3, 4, ref.robot.n_act)
    assert J.shape == (3, 4, ref.robot.n_act, ref.robot.n_pose)
    np.testing.assert_allclose(q.reshape(12, -1).numpy(), ref.q_a[:12], atol=FLOAT64)


def test_fk_recovers_pose(ref):
    res = solve_fk(ref.robot, ref.q_a)
    assert res.ok.all(), f"{(~res.ok).sum()} FK answers not ok: {set(res.status[~res.ok])}"
    np.testing.assert_allclose(res.pose, ref.poses, atol=FLOAT64, rtol=0)
    assert res.residual.max() < 1e-11


def test_fk_single_calls_report_iterations(ref):
    res = solve_fk(ref.robot, ref.q_a[:5], mapped=False)
    assert res.ok.all()
    assert ((res.iterations >= 1) & (res.iterations < 20)).all()
    np.testing.assert_allclose(res.pose, ref.poses[:5], atol=FLOAT64)


def test_fk_reports_non_convergence_not_success(ref):
    fk = CasadiFK(ref.robot, max_iter=1)
    res = fk.solve(ref.q_a[:20], mapped=False)
    assert (~res.converged).any()
    assert (res.status[~res.converged] == "not converged").all()
    assert not res.ok[~res.converged].any()


def _mirrored(pose: np.ndarray) -> np.ndarray:
    """The pose of the platform reflected through the base plane (same leg lengths)."""
    S = np.diag([1.0, 1.0, -1.0])
    out = pose.copy()
    out[2] = -pose[2]
    if len(pose) == 6:
        R = S @ rotation_from_rpy(torch.as_tensor(pose[3:])).numpy() @ S
        out[3:] = pin.rpy.matrixToRpy(R)
    return out


@pytest.mark.parametrize("name", ["sps6_prototype", "delta_kr3_legs"])
def test_fk_flags_wrong_assembly_mode(name):
    from conftest import reference_for

    ref = reference_for(name)
    mirrored = _mirrored(ref.poses[0])
    cf = ClosedFormKinematics(ref.robot)
    np.testing.assert_allclose(cf.q_a(torch.as_tensor(mirrored)).numpy(), ref.q_a[0], atol=FLOAT64)
    # Seed the legs on the mirrored branch too: first universal joint turned by pi.
    q_seed = ref.robot.neutral_configuration(mirrored)
    for leg in ref.robot.legs:
        q_seed[ref.robot.model.joints[leg.joint_ids[0]].idx_q] = np.pi
    asm = PinocchioKinematics(ref.robot).assemble(mirrored, q_seed=q_seed)
    np.testing.assert_allclose(asm.q_a, ref.q_a[0], atol=FLOAT64)
    res = solve_fk(ref.robot, ref.q_a[0], seed=asm.q)
    assert res.converged
    np.testing.assert_allclose(res.pose, mirrored, atol=1e-8)
    assert not res.working_mode and not res.ok
    assert res.status == "wrong assembly mode"


def test_fk_refuses_bad_input(ref):
    r = ref.robot
    q = ref.q_a[0].copy()
    q[1] = r.actuators[1].upper + 0.01
    with pytest.raises(
        LimitError,
        match=rf"{r.actuators[1].joint} = .* outside .* by 10\.0000 mm|"
        rf"{r.actuators[1].joint} = .* outside .* by 0\.5730 deg",
    ):
        solve_fk(r, q)
    q[1] = np.nan
    with pytest.raises(LimitError, match="not finite"):
        solve_fk(r, q)
    with pytest.raises(LimitError, match=r"shape \(\.\.\., \d\)"):
        solve_fk(r, ref.q_a[0][:-1])


def test_pytorch_kinematics_chain_puts_anchors_where_pinocchio_does(ref):
    r = ref.robot
    chain = pk.build_chain_from_urdf(r.urdf_xml.encode()).to(dtype=torch.float64)
    names = chain.get_joint_parameter_names()
    th = torch.zeros(100, len(names), dtype=torch.float64)
    for k, j in enumerate(r.pose_joint_ids):
        th[:, names.index(r.model.names[j])] = torch.as_tensor(ref.poses[:100, k])
    frames = chain.forward_kinematics(th)
    P_pk = torch.stack([frames[leg.closure.anchor].get_matrix()[:, :3, 3] for leg in r.legs], 1)
    P_pin = pinocchio_anchors(r, ref.poses[:100])
    np.testing.assert_allclose(P_pk.numpy(), P_pin, atol=PK_FLOAT32_OFFSETS, rtol=0)


def test_euler_rate_map_matches_pinocchio():
    rng = np.random.default_rng(3)
    for rpy in rng.uniform(-1, 1, (20, 3)):
        E = euler_rate_to_angular_velocity(torch.as_tensor(rpy)).numpy()
        np.testing.assert_allclose(E, pin.rpy.computeRpyJacobian(rpy, pin.WORLD), atol=1e-14)
        R = rotation_from_rpy(torch.as_tensor(rpy)).numpy()
        np.testing.assert_allclose(R, pin.rpy.rpyToMatrix(*rpy), atol=1e-14)
        R_pk = pk.transforms.euler_angles_to_matrix(torch.as_tensor(rpy).flip(-1), "ZYX").numpy()
        np.testing.assert_allclose(R, R_pk, atol=1e-14)  # the library's form of the same convention
