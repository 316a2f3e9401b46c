"""Property tests: whatever gains, steps, targets and schemas, a result never holds NaN set-points,
and every sample is either ok or reported diverged with its step; unstable gains are refused."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pkpmp import LimitError, load_robot, sample_workspace
from pkpmp.kinematics import ClosedFormKinematics
from pkpmp.pmp import PMPConfig, UnstableGainError, run_pmp

ROBOT = load_robot("stewart_sim")
CF = ClosedFormKinematics(ROBOT)


class NoisySchema:
    """An untrained / badly trained schema: analytic q_a, Jacobian with large seeded noise."""

    def __init__(self, scale: float, seed: int):
        self.robot, self.scale = ROBOT, scale
        self.gen = torch.Generator().manual_seed(seed)

    def q_a(self, pose):
        return CF.q_a(pose)

    def J_inv(self, pose):
        J = CF.J_inv(pose)
        return J + self.scale * torch.randn(J.shape, generator=self.gen, dtype=J.dtype)

    def q_a_and_J_inv(self, pose):
        return self.q_a(pose), self.J_inv(pose)

    def pose_kernel(self):
        """One pose in numpy, for the one-robot loop: the same kind of noise, from a numpy generator."""
        kernel, rng = CF.pose_kernel(), np.random.default_rng(int(torch.randint(0, 2**31, (1,), generator=self.gen)))

        def noisy(T):
            q, J = kernel(T)
            return q, J + self.scale * rng.standard_normal(J.shape)

        return noisy


class UntrainedMLP:
    """A randomly initialised network as body schema (Jacobian by autograd)."""

    def __init__(self, seed: int):
        torch.manual_seed(seed)
        self.robot = ROBOT
        self.net = torch.nn.Sequential(torch.nn.Linear(6, 32), torch.nn.SiLU(), torch.nn.Linear(32, 6)).double()
        self.mid = torch.as_tensor((ROBOT.stroke_lower + ROBOT.stroke_upper) / 2)

    def q_a(self, pose):
        return self.mid + 0.05 * self.net(pose)

    def J_inv(self, pose):
        return torch.func.vmap(torch.func.jacrev(self.q_a))(pose.reshape(-1, 6)).reshape(*pose.shape[:-1], 6, 6)

    def q_a_and_J_inv(self, pose):
        return self.q_a(pose), self.J_inv(pose)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    K=st.floats(0.1, 3000.0),
    dt=st.floats(1e-4, 0.02),
    margin=st.floats(-0.5, 0.5),
    schema_kind=st.sampled_from(["analytic", "noisy", "untrained"]),
    check=st.booleans(),
    seed=st.integers(0, 10_000),
    D=st.sampled_from([0.0, 0.3]),
    one_robot=st.booleans(),
)
@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_pmp_never_returns_nan(K, dt, margin, schema_kind, check, seed, D, one_robot):
    """``one_robot``: a single target, which runs the one-robot numpy loop for the schemas that have a
    one-pose kernel (analytic, noisy) and the batched loop for the others."""
    half = (ROBOT.workspace_upper - ROBOT.workspace_lower) / 2
    poses = torch.as_tensor(sample_workspace(ROBOT, 3, seed=seed, margin=margin * half))
    q_t = CF.q_a(poses)
    in_stroke = ((q_t >= torch.as_tensor(ROBOT.stroke_lower)) & (q_t <= torch.as_tensor(ROBOT.stroke_upper))).all(-1)
    if not in_stroke.any():
        return
    q_t = q_t[in_stroke][:1] if one_robot else q_t[in_stroke]
    schema = {"analytic": CF, "noisy": NoisySchema(5.0, seed), "untrained": UntrainedMLP(seed)}[schema_kind]
    cfg = PMPConfig(K=K, D=D, dt=dt, duration=min(0.4, 200 * dt), tau=min(0.3, 150 * dt), check_stability=check)
    try:
        res = run_pmp(schema, q_t, torch.as_tensor(ROBOT.home_pose), cfg)
    except UnstableGainError as e:
        assert check and "largest stable gain" in str(e)
        return
    except LimitError as e:  # only an untrained schema can put the start pose out of stroke
        assert schema_kind == "untrained" and str(e).startswith("start pose")
        return
    for x in (res.pose, res.q_a, res.q_ref, res.force, res.pose_rate):
        assert torch.isfinite(x).all()
    for s, v in zip(res.status, res.valid_steps):
        assert s == "ok" and v == cfg.steps or (s.startswith("diverged: ") and f"at step {v + 1}" in s)
    # Actuator states of the result stay inside the stroke.
    q = res.q_a.numpy()
    assert (q >= ROBOT.stroke_lower - 1e-12).all() and (q <= ROBOT.stroke_upper + 1e-12).all()
    assert np.isfinite(res.step_time)
