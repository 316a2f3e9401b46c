"""What the bus and physics benchmarks share: a calibration scan through the workspace, the parametric fit of
300 of its pairs, and the targets the closed loop then goes to."""

from __future__ import annotations

import numpy as np
import torch

from pkpmp.calibration import Calibration, identify
from pkpmp.kinematics import ClosedFormKinematics
from pkpmp.kinematics.sampling import sample_workspace
from pkpmp.pmp import min_jerk_reference


def scan_path(robot, start: np.ndarray, n_waypoints: int, segment: float, dt: float = 0.004) -> np.ndarray:
    """Actuator set-points through ``n_waypoints`` seeded workspace poses (seed 1), a minimum-jerk segment of
    ``segment`` seconds each (the profile's duration 0.9 or so of it), from ``start``."""
    cf = ClosedFormKinematics(robot)
    P = torch.as_tensor(sample_workspace(robot, n_waypoints, seed=1))
    cur = torch.as_tensor(start)
    t = torch.arange(0, segment, dt, dtype=torch.float64)
    segs = []
    for q in cf.q_a(P):
        seg, _ = min_jerk_reference(cur, q, t, segment - 0.1)
        segs.append(seg)
        cur = q
    return torch.cat(segs).numpy()


def calibrate_300(robot, poses: np.ndarray, q_meas: np.ndarray) -> tuple[Calibration, ClosedFormKinematics]:
    """The parametric calibration from 300 of the pairs spread along the path, and its closed-form schema."""
    pick = np.linspace(0, len(poses) - 1, 300).astype(int)
    cal = identify(robot, poses[pick], q_meas[pick])
    return cal, ClosedFormKinematics(cal.calibrated_robot())


def interior_targets(robot) -> np.ndarray:
    """5 seeded targets in the inner half of the workspace (seed 7)."""
    return sample_workspace(robot, 5, seed=7, margin=-0.5 * (robot.workspace_upper - robot.workspace_lower) / 2)
