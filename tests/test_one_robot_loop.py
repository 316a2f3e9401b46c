"""One-pose numpy kernels and the one-robot PMP loop, against the batched torch code they mirror
(and, for the kernels, against central differences and Pinocchio)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import central_targets
from tolerances import DIFFERENCES, FLOAT64

from pkpmp import load_robot, sample_workspace
from pkpmp.kinematics import ClosedFormKinematics, PinocchioKinematics
from pkpmp.kinematics.crosscheck import central_difference_jacobian
from pkpmp.kinematics.limits import inverse_condition_number
from pkpmp.learn import RECIPES, build_model, train_schema
from pkpmp.learn.models import LearnedSchema
from pkpmp.learn.transform import TransformLayer
from pkpmp.pmp import PMPConfig, conditioning_along, run_pmp

# float32 networks: q to ~1e-7 relative of ~1 m, J_inv to ~1e-6 relative of its largest entry.
NETWORK_Q, NETWORK_J = 1e-6, 1e-5


def _kernel_batch(kernel, poses):
    out = [kernel(T) for T in poses]
    return np.stack([q for q, _ in out]), np.stack([J for _, J in out])


def test_closed_form_kernel_equals_batched_torch_and_pinocchio(ref):
    cf = ClosedFormKinematics(ref.robot)
    poses = ref.poses[:300]
    q_k, J_k = _kernel_batch(cf.pose_kernel(), poses)
    q_t, J_t = cf.q_a_and_J_inv(torch.as_tensor(poses))
    np.testing.assert_allclose(q_k, q_t.numpy(), atol=1e-13, rtol=0)
    np.testing.assert_allclose(J_k, J_t.numpy(), atol=1e-13, rtol=0)
    np.testing.assert_allclose(q_k, ref.q_a[:300], atol=FLOAT64, rtol=0)  # Pinocchio assembly
    np.testing.assert_allclose(J_k, ref.J_inv[:300], atol=FLOAT64, rtol=0)  # Pinocchio constraints + IFT
    kernel = cf.pose_kernel()
    J_fd = central_difference_jacobian(lambda x: np.stack([kernel(T)[0] for T in x]), poses[:20])
    np.testing.assert_allclose(J_k[:20], J_fd, atol=DIFFERENCES, rtol=0)


def test_closed_form_kernel_gives_nan_for_unreachable_pose():
    robot = load_robot("delta_rotary")
    q, J = ClosedFormKinematics(robot).pose_kernel()(np.array([5.0, 0.0, 0.0]))
    assert np.isnan(q).all() and np.isnan(J).all()


@pytest.mark.parametrize("name", ["sps6_prototype", "delta_rotary"])
def test_transform_kernel_equals_forward_with_jacobian(name):
    robot = load_robot(name)
    layer = TransformLayer(robot)
    poses = sample_workspace(robot, 100, seed=3)
    P, dP = layer.forward_with_jacobian(torch.as_tensor(poses))
    out = [layer.pose_kernel()(T) for T in poses]
    np.testing.assert_allclose(np.stack([p for p, _ in out]), P.numpy(), atol=1e-13, rtol=0)
    np.testing.assert_allclose(np.stack([d for _, d in out]), dP.numpy(), atol=1e-13, rtol=0)


@pytest.mark.parametrize("kind", ["ann", "pinn", "legwise"])
@pytest.mark.parametrize("name", ["sps6_prototype", "delta_rotary"])
def test_learned_kernels_equal_autograd(kind, name):
    """The numpy kernel against plain autograd through the torch model (not the chain rule it mirrors)."""
    robot = load_robot(name)
    model = build_model(robot, kind, seed=5)
    poses = sample_workspace(robot, 40, seed=4)
    q_k, J_k = _kernel_batch(model.pose_kernel(), poses)
    q_t, J_t = LearnedSchema.q_a_and_J_inv(model, torch.as_tensor(poses))
    assert q_k.dtype == J_k.dtype == np.float64
    np.testing.assert_allclose(q_k, q_t.numpy(), atol=NETWORK_Q, rtol=0)
    np.testing.assert_allclose(J_k, J_t.numpy(), atol=NETWORK_J * np.abs(J_t.numpy()).max(), rtol=0)


# --- the one-robot loop against the batched loop -------------------------------------------------


@pytest.fixture(scope="module")
def sps6():
    return central_targets("sps6_prototype", 2, seed=21, fraction=0.4)[:3]


def _both_loops(schema, q_t, pose0, cfg, **kw):
    """The same sample alone (one-robot numpy loop) and twice in a batch (batched torch loop)."""
    one = run_pmp(schema, q_t, pose0, cfg, **kw)
    two = run_pmp(schema, q_t.expand(2, -1), pose0, cfg, **kw)
    return one, two


def _assert_same_run(one, two, atol=1e-10, dt=0.004):
    """Same status and trajectories: states to ``atol``, rates (force, pose rate) to ``atol / dt``."""
    assert one.status == two.status[:1] and one.valid_steps[0] == two.valid_steps[0]
    for a, b, tol in (
        (one.pose, two.pose, atol),
        (one.q_a, two.q_a, atol),
        (one.force, two.force, atol / dt),
        (one.pose_rate, two.pose_rate, atol / dt),
    ):
        np.testing.assert_allclose(a[:, 0].numpy(), b[:, 0].numpy(), atol=tol, rtol=0)


CONFIGS = {
    "default": PMPConfig(K=100.0, duration=2.0),
    "damped, B_Q, C": PMPConfig(K=100.0, D=0.5, B_Q=0.1, C=(1, 1, 1, 0.8, 0.8, 0.8), duration=2.0),
    "damped inverse": PMPConfig(K=100.0, D=(0.2, 0.3, 0.4, 0.5, 0.6, 0.7), duration=2.0),
    "start metric": PMPConfig(K=100.0, admittance="metric", duration=2.0),
    "scalar admittance": PMPConfig(K=40.0, admittance=2.0, duration=2.0),
    "transpose": PMPConfig(K=40.0, mapping="transpose", duration=2.0, check_stability=False),
    "dls": PMPConfig(K=100.0, mapping="dls", dls_lambda=1e-3, duration=2.0),
    "integrated": PMPConfig(K=100.0, feedback="integrated", duration=2.0),
    "terminal attractor": PMPConfig(K=100.0, time_base="terminal_attractor", duration=2.0),
    "vtgs": PMPConfig(K=100.0, reference="vtgs", duration=2.0),
    "constant": PMPConfig(K=20.0, reference="constant", duration=2.0),
    "per-actuator K": PMPConfig(K=(50, 60, 70, 80, 90, 100), duration=2.0),
}


@pytest.mark.parametrize("name", list(CONFIGS))
def test_one_robot_loop_equals_batched_loop(sps6, name):
    robot, cf, q_t = sps6
    one, two = _both_loops(cf, q_t[0], torch.as_tensor(robot.home_pose), CONFIGS[name])
    assert one.ok.all(), one.status
    _assert_same_run(one, two)
    assert one.schema is cf


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_one_robot_loop_with_learned_schema_and_measured_feedback(sps6):
    robot, cf, q_t = sps6
    pinn = build_model(robot, "pinn", seed=1)
    train_schema(robot, pinn, RECIPES["quick"].with_overrides(n_samples=4000, epochs=3, batch_size=256), progress=False)
    cfg = PMPConfig(K=100.0, duration=1.0)
    one, two = _both_loops(pinn, q_t[0], torch.as_tensor(robot.home_pose), cfg)
    assert one.ok.all(), one.status
    # A float32 network resolves q to ~1e-7 m and the two paths round differently (float64 vs float32
    # anchors into the network): ~3 urad of yaw apart along the path, far below any equation error.
    _assert_same_run(one, two, atol=1e-5)

    calls = []

    def measure(k, pose):  # a drive that reports the analytic leg lengths, 1 um quantised
        calls.append(pose.shape)
        return torch.round(cf.q_a(pose) * 1e6) / 1e6

    cfg = PMPConfig(K=100.0, duration=1.0, feedback="measured")
    one, two = _both_loops(cf, q_t[0], torch.as_tensor(robot.home_pose), cfg, measure=measure)
    _assert_same_run(one, two)
    assert calls[0] == (1, 6) and calls[-1] == (2, 6)


@pytest.mark.parametrize(
    "cfg, reason",
    [
        (PMPConfig(K=900.0, check_stability=False), "diverged: "),
        (PMPConfig(K=100.0, divergence_factor=1e-3), "diverged: error growing without bound at step 1"),
    ],
)
def test_one_robot_guard_decides_as_batched_guard(sps6, cfg, reason):
    robot, cf, q_t = sps6
    one, two = _both_loops(cf, q_t[0], torch.as_tensor(robot.home_pose), cfg)
    assert one.status[0].startswith(reason), one.status
    _assert_same_run(one, two, atol=1e-7)
    for x in (one.pose, one.q_a, one.force, one.pose_rate):
        assert torch.isfinite(x).all()
    k = one.valid_steps[0]
    assert (one.pose[k + 1 :] == one.pose[k]).all() and (one.force[k:] == 0).all()


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_one_robot_singular_jacobian_is_stopped(sps6):
    robot, cf, q_t = sps6

    class Singular:
        def __init__(self):
            self.robot = robot

        def q_a_and_J_inv(self, pose):
            q, J = cf.q_a_and_J_inv(pose)
            return q, J * torch.tensor([1.0, 1, 1, 1, 1, 0], dtype=J.dtype)  # yaw column zero: singular

        def J_inv(self, pose):
            return self.q_a_and_J_inv(pose)[1]

        def q_a(self, pose):
            return cf.q_a(pose)

        def pose_kernel(self):
            kernel = cf.pose_kernel()

            def k(T):
                q, J = kernel(T)
                J[:, 5] = 0.0
                return q, J

            return k

    one, two = _both_loops(
        Singular(), q_t[0], torch.as_tensor(robot.home_pose), PMPConfig(K=100.0, check_stability=False)
    )
    assert one.status[0] == "diverged: non-finite state at step 1" == two.status[0]
    assert torch.isfinite(one.pose).all()


def test_result_conditioning_along_path(sps6):
    robot, cf, q_t = sps6
    res = run_pmp(cf, q_t, torch.as_tensor(robot.home_pose), PMPConfig(K=100.0, duration=1.0))
    cond = res.conditioning
    assert cond.shape == (res.pose.shape[0], 2)
    np.testing.assert_array_equal(cond, conditioning_along(res, cf))
    # Independent: Pinocchio's constraint Jacobian at a few poses of the path.
    pk = PinocchioKinematics(robot)
    poses = res.pose[::50, 1].numpy()
    J = pk.J_inv_constraints(pk.assemble(poses).q)
    np.testing.assert_allclose(cond[::50, 1], inverse_condition_number(J, robot.characteristic_length), atol=1e-9)
