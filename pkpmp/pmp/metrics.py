"""Metrics of PMP trajectories (SI inside; reports print mm).

- final set-point consistency (the paper's metric): ``q_target - q_a_analytic(T_final)``,
  RMSE / MAE / MAD (max absolute deviation) over the actuators, per sample;
- tracking: the command-following residual ``q_ref - q`` over the whole horizon, MAE / RMSE;
- settling time: first time after which every actuator stays within ``band`` of its target.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from pkpmp.kinematics.schema import BodySchema
from pkpmp.pmp.engine import PMPResult

__all__ = ["PMPMetrics", "compute_metrics"]


@dataclass(frozen=True)
class PMPMetrics:
    """Per-sample metrics ``(B,)`` [m or rad; s for times]."""

    final_rmse: np.ndarray
    final_mae: np.ndarray
    final_mad: np.ndarray
    tracking_mae: np.ndarray
    tracking_rmse: np.ndarray
    settling_time: np.ndarray  # inf if never settled


def compute_metrics(result: PMPResult, analytic: BodySchema, band: float = 2e-5) -> PMPMetrics:
    """Metrics of ``result``, with ``analytic`` the geometry that scores the final pose.

    Args:
        result: a PMP run.
        analytic: the reference schema (closed form) for the final set-point consistency.
        band: settling band around the target [m] (the paper's +-0.02 mm).
    """
    with torch.no_grad():
        e_final = (result.q_target - analytic.q_a(result.final_pose)).cpu().numpy()
        r = (result.q_ref - result.q_a).cpu().numpy()
        dist = (result.q_a - result.q_target).abs().amax(-1).cpu().numpy()  # (steps+1, B)
    outside = dist > band
    # last index outside the band; settled afterwards
    last_out = np.where(outside.any(0), outside.shape[0] - 1 - np.argmax(outside[::-1], axis=0), -1)
    t = result.time.cpu().numpy()
    settle = np.where(last_out < len(t) - 1, t[np.minimum(last_out + 1, len(t) - 1)], np.inf)
    return PMPMetrics(
        final_rmse=np.sqrt((e_final**2).mean(-1)), final_mae=np.abs(e_final).mean(-1),
        final_mad=np.abs(e_final).max(-1), tracking_mae=np.abs(r).mean((0, 2)),
        tracking_rmse=np.sqrt((r**2).mean((0, 2))), settling_time=settle)
