"""The PMP engine, its references and metrics. Depends on the body-schema protocol only."""

from pkpmp.pmp.engine import PMPConfig, PMPResult, UnstableGainError, run_pmp, stable_gain_limit
from pkpmp.pmp.metrics import PMPMetrics, compute_metrics
from pkpmp.pmp.references import constant_reference, min_jerk, min_jerk_reference

__all__ = ["PMPConfig", "PMPMetrics", "PMPResult", "UnstableGainError", "compute_metrics",
           "constant_reference", "min_jerk", "min_jerk_reference", "run_pmp", "stable_gain_limit"]
