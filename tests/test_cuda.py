"""The engine and the learned schemas on a CUDA device, against the same run on the CPU.

Skipped where no CUDA device is present (this project's CI and development machines have none);
run it on a GPU machine with ``python -m pytest tests/test_cuda.py``.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import central_targets

from pkpmp.learn import RECIPES, build_model, train_schema
from pkpmp.pmp import PMPConfig, compute_metrics, run_pmp

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")


@pytest.fixture(scope="module")
def sps6():
    return central_targets("sps6_prototype", 64, seed=2, fraction=0.4)[:3]


@pytest.mark.parametrize("dtype, atol", [(torch.float64, 1e-9), (torch.float32, 1e-5)])
def test_batched_pmp_on_cuda_equals_cpu(sps6, dtype, atol):
    robot, cf, q_t = sps6
    cfg = PMPConfig(K=100.0, duration=2.0, D=0.2, B_Q=0.05)
    home = torch.as_tensor(robot.home_pose)
    cpu = run_pmp(cf, q_t.to(dtype), home.to(dtype), cfg)
    gpu = run_pmp(cf, q_t.to("cuda", dtype), home.to("cuda", dtype), cfg)
    assert gpu.pose.device.type == "cuda" and gpu.status == cpu.status
    np.testing.assert_allclose(gpu.pose.cpu().numpy(), cpu.pose.numpy(), atol=atol, rtol=0)
    assert compute_metrics(gpu, cf).final_mad.max() < (1e-12 if dtype == torch.float64 else 1e-6)
    assert gpu.conditioning.shape == (cfg.steps + 1, len(q_t))


def test_learned_schema_trains_and_runs_on_cuda(sps6):
    robot, cf, q_t = sps6
    model = build_model(robot, "pinn", seed=0)
    res = train_schema(
        robot, model, RECIPES["quick"].with_overrides(n_samples=4000, epochs=2), progress=False, device="cuda"
    )
    assert res.model.q_lo.device.type == "cuda" and np.isfinite(res.val_rmse)
    q, J = res.model.q_a_and_J_inv(torch.as_tensor(robot.home_pose, device="cuda")[None])
    q_cpu, J_cpu = res.model.cpu().q_a_and_J_inv(torch.as_tensor(robot.home_pose)[None])
    np.testing.assert_allclose(q.cpu().numpy(), q_cpu.numpy(), atol=1e-6)
    np.testing.assert_allclose(J.cpu().numpy(), J_cpu.numpy(), atol=1e-4 * np.abs(J_cpu.numpy()).max())
