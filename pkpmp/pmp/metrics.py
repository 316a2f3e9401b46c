"""Metrics of PMP trajectories (SI inside; reports print mm).

- final set-point consistency (the paper's metric): ``q_target - q_a_analytic(T_final)``,
  RMSE / MAE / MAD (maximum absolute deviation) over the actuators, per sample;
- tracking: the command-following residual ``q_ref - q`` over the whole horizon, MAE / RMSE;
- settling time: first time after which every actuator stays within ``band`` of its target;
- for a learned schema: its internal deviation from the analytic replay of the same pose
  trajectory (``q_schema(T_k) - q_analytic(T_k)``), the model discrepancy at the final
  pose, and the relative Frobenius error of its ``J_inv`` along the path;
- conditioning of ``J_inv`` along the path (``sigma_min / sigma_max``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from pkpmp.kinematics.closed_form import ClosedFormKinematics
from pkpmp.kinematics.geometric import geometric_schema
from pkpmp.kinematics.limits import inverse_condition_number
from pkpmp.kinematics.pinocchio_backend import PinocchioKinematics
from pkpmp.kinematics.schema import BodySchema
from pkpmp.pmp.engine import PMPResult

__all__ = ["PMPMetrics", "compute_metrics", "conditioning_along"]


@dataclass(frozen=True)
class PMPMetrics:
    """Per-sample metrics ``(B,)`` [m or rad; s for times; 1 for ratios].

    ``internal_deviation``, ``model_discrepancy`` and ``J_rel_error`` are ``None`` when the
    scored schema is the analytic one.
    """

    final_rmse: np.ndarray
    final_mae: np.ndarray
    final_mad: np.ndarray
    tracking_mae: np.ndarray
    tracking_rmse: np.ndarray
    settling_time: np.ndarray  # inf if never settled
    internal_deviation: np.ndarray | None = None  # max over the path of |q_schema - q_analytic|
    model_discrepancy: np.ndarray | None = None  # |q_schema - q_analytic| at the final pose, max over actuators
    J_rel_error: np.ndarray | None = None  # max over the path of ||J_s - J_a||_F / ||J_a||_F


def compute_metrics(
    result: PMPResult,
    analytic: BodySchema | None = None,
    schema: BodySchema | None = None,
    band: float = 2e-5,
    tracking_window: float | None = None,
) -> PMPMetrics:
    """Metrics of ``result``.

    Args:
        result: a PMP run (it knows its schema and robot: ``compute_metrics(result)`` is enough).
        analytic: the reference geometry that scores the final pose; default the robot's own
            (:func:`~pkpmp.kinematics.geometric.geometric_schema`: closed form or Pinocchio).
        schema: the schema that drove the run, if it is not ``analytic`` (a learned one); default
            the run's own schema when it is a learned one.
        band: settling band around the target [m or rad] (the paper's +-0.02 mm).
        tracking_window: average the tracking residual over ``t <= tracking_window`` [s] (the
            paper's Table I uses the 1.5 s of the reference); ``None`` for the whole horizon.
    """
    if analytic is None:
        analytic = geometric_schema(result.schema.robot)
    if schema is None and not isinstance(result.schema, (ClosedFormKinematics, PinocchioKinematics)):
        schema = result.schema
    with torch.no_grad():
        e_final = (result.q_target - analytic.q_a(result.final_pose)).cpu().numpy()
        r = (result.q_ref - result.q_a).cpu().numpy()
        if tracking_window is not None:
            r = r[: int(np.searchsorted(result.time.cpu().numpy(), tracking_window + 1e-12))]
        dist = (result.q_a - result.q_target).abs().amax(-1).cpu().numpy()  # (steps+1, B)
        extra = {}
        if schema is not None and schema is not analytic:
            q_s, J_s = schema.q_a_and_J_inv(result.pose)
            q_an, J_an = analytic.q_a_and_J_inv(result.pose)
            dev = (q_s - q_an).abs().amax(-1)
            rel = torch.linalg.matrix_norm(J_s - J_an) / torch.linalg.matrix_norm(J_an)
            extra = dict(
                internal_deviation=dev.amax(0).cpu().numpy(),
                model_discrepancy=dev[-1].cpu().numpy(),
                J_rel_error=rel.amax(0).cpu().numpy(),
            )
    outside = dist > band
    last_out = np.where(outside.any(0), outside.shape[0] - 1 - np.argmax(outside[::-1], axis=0), -1)
    t = result.time.cpu().numpy()
    settle = np.where(last_out < len(t) - 1, t[np.minimum(last_out + 1, len(t) - 1)], np.inf)
    return PMPMetrics(
        final_rmse=np.sqrt((e_final**2).mean(-1)),
        final_mae=np.abs(e_final).mean(-1),
        final_mad=np.abs(e_final).max(-1),
        tracking_mae=np.abs(r).mean((0, 2)),
        tracking_rmse=np.sqrt((r**2).mean((0, 2))),
        settling_time=settle,
        **extra,
    )


def conditioning_along(result: PMPResult, schema: BodySchema) -> np.ndarray:
    """``(steps + 1, B)`` inverse condition number of ``schema``'s ``J_inv`` along each trajectory
    (e.g. the analytic conditioning along a learned schema's run; the run's own schema gives
    :attr:`PMPResult.conditioning`)."""
    with torch.no_grad():
        J = schema.J_inv(result.pose).cpu().numpy()
    return inverse_condition_number(J, schema.robot.characteristic_length, schema.robot.angular_coordinates)
