"""The PMP engine, its references, metrics, FK cross-check, export and plots.

Depends on the body-schema protocol only, never on ``pkpmp.learn``.
"""

from pkpmp.pmp.crosscheck import FKCrossCheck, fk_cross_check
from pkpmp.pmp.engine import PMPConfig, PMPResult, UnstableGainError, run_pmp, stable_gain_limit
from pkpmp.pmp.export import write_csv, write_npz
from pkpmp.pmp.metrics import PMPMetrics, compute_metrics, conditioning_along
from pkpmp.pmp.references import (
    PRIMITIVES,
    constant_reference,
    min_jerk,
    min_jerk_reference,
    pose_primitive,
    pose_reference_to_actuator,
    primitive_sequence,
    terminal_attractor_gain,
    vtgs_reference,
)

__all__ = [
    "FKCrossCheck",
    "PMPConfig",
    "PMPMetrics",
    "PMPResult",
    "PRIMITIVES",
    "UnstableGainError",
    "compute_metrics",
    "conditioning_along",
    "constant_reference",
    "fk_cross_check",
    "min_jerk",
    "min_jerk_reference",
    "pose_primitive",
    "pose_reference_to_actuator",
    "primitive_sequence",
    "run_pmp",
    "stable_gain_limit",
    "terminal_attractor_gain",
    "vtgs_reference",
    "write_csv",
    "write_npz",
]
