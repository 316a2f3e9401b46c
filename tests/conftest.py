"""Shared fixtures: the bundled robots and a Pinocchio reference computed once per robot."""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))

import pkpmp  # noqa: E402
from pkpmp.kinematics import PinocchioKinematics, sample_workspace  # noqa: E402

# One torch thread: the suite's tensors are small, and on two cores intra-op threads only add
# synchronisation (a batched B = 8 PMP step went from 5.2 ms to 1.3 ms).
torch.set_num_threads(1)

ROOT = Path(__file__).resolve().parents[1]
#: the development corpus of descriptions by other authors (``../shared/external_robots``, beside the checkout
#: on every development machine and in CI, or where ``PKPMP_EXTERNAL_ROBOTS`` says); tests read third-party
#: files there, never from a copy
_CANDIDATES = [Path(os.environ["PKPMP_EXTERNAL_ROBOTS"])] if os.environ.get("PKPMP_EXTERNAL_ROBOTS") else []
EXTERNAL = next((p for p in [*_CANDIDATES, *(q / "shared" / "external_robots" for q in ROOT.parents)] if p.is_dir()),
                None)  # fmt: skip
GEPETTO = EXTERNAL / "gepetto" if EXTERNAL is not None else ROOT / "missing-external-robots"
needs_external = pytest.mark.skipif(EXTERNAL is None, reason="the corpus ../shared/external_robots is not here")
ROBOTS = ("stewart_sim", "sps6_prototype", "delta_kr3_legs", "delta_rotary")
N_POSES = 1000


@dataclass(frozen=True)
class Reference:
    robot: pkpmp.Robot
    poses: np.ndarray  # (N, n_pose)
    q: np.ndarray  # (N, nq) assembled configurations
    q_a: np.ndarray  # (N, n_act) Pinocchio assembly
    J_inv: np.ndarray  # (N, n_act, n_pose) Pinocchio constraints + IFT


_REFS: dict[str, Reference] = {}


def reference_for(name: str) -> Reference:
    if name not in _REFS:
        robot = pkpmp.load_robot(ROOT / "urdf" / f"{name}.urdf")
        pk = PinocchioKinematics(robot)
        poses = sample_workspace(robot, N_POSES, seed=1234)
        asm = pk.assemble(poses)
        assert asm.converged.all(), f"{name}: Pinocchio assembly failed on sampled poses"
        _REFS[name] = Reference(robot, poses, asm.q, asm.q_a, pk.J_inv_constraints(asm.q))
    return _REFS[name]


def pinocchio_anchors(robot: pkpmp.Robot, poses: np.ndarray) -> np.ndarray:
    """The platform anchors ``(N, n_legs, 3)`` [m] at poses ``(N, n_pose)`` from Pinocchio's frame placements
    (the pose chain at the pose, legs at zero: anchors are rigid with the platform): a reference."""
    import pinocchio as pin

    data = robot.model.createData()
    out = np.empty((len(poses), len(robot.legs), 3))
    for k, T in enumerate(np.asarray(poses, dtype=float)):
        pin.framesForwardKinematics(robot.model, data, robot.neutral_configuration(T))
        for i, leg in enumerate(robot.legs):
            out[k, i] = data.oMf[leg.anchor_frame_id].translation
    return out


def central_targets(name: str, n: int, seed: int, fraction: float):
    """``robot, closed form, q_target (n, n_act), poses (n, n_pose)``: seeded poses in the central
    ``fraction`` of the workspace box (moderate motions from home)."""
    from pkpmp.kinematics import ClosedFormKinematics

    robot = pkpmp.load_robot(name)
    cf = ClosedFormKinematics(robot)
    half = (robot.workspace_upper - robot.workspace_lower) / 2
    poses = torch.as_tensor(sample_workspace(robot, n, seed=seed, margin=-(1 - fraction) * half))
    return robot, cf, cf.q_a(poses), poses


@pytest.fixture(params=ROBOTS)
def ref(request) -> Reference:
    return reference_for(request.param)


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)
