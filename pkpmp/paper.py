"""Reproduction of the paper's Table I (stiffness sweep) and Table II (generalisation).

Both run on ``sps6_prototype`` with the minimum-jerk reference over 1.5 s, dt = 4 ms, a 6 s
horizon, zero actuator damping and a pose-side damping ``B_Q = 0.02`` (the paper applies
one but does not give its value), the admittance normalised by the metric along the path.
Tracking MAE/RMSE are averaged over the 1.5 s of the reference: that reading reproduces the
paper's Table I (e.g. 0.570 mm at K = 100 for its 0.5659 mm) for a target with an 84 mm mean
actuator stroke, which is the target used here. A learned schema supplies ``J_inv`` while the
spring acts on the robot's real leg lengths (measured feedback from the analytic geometry): that
is the paper's loop, and it is why its ANN and PINN final errors are both tiny -- the fixed point
is set by the real lengths, the learned Jacobian shapes the path. Final errors are scored with the
analytic geometry (the paper's metric) and every final pose is cross-checked with CasADi FK.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import torch

from pkpmp.errors import PkpmpError
from pkpmp.kinematics.closed_form import ClosedFormKinematics
from pkpmp.kinematics.schema import BodySchema
from pkpmp.pmp.crosscheck import fk_cross_check
from pkpmp.pmp.engine import PMPConfig, PMPResult, run_pmp
from pkpmp.pmp.metrics import PMPMetrics, compute_metrics
from pkpmp.robot.description import Robot

__all__ = [
    "TABLE1_K",
    "TABLE1_TARGET",
    "TABLE2_TARGETS",
    "PAPER_TABLE1",
    "PAPER_TABLE2",
    "Row",
    "run_row",
    "paper_config",
    "table1",
    "table2",
    "format_table1",
    "format_table2",
    "OutsideErrors",
    "outside_errors",
]

TABLE1_K = (5.0, 20.0, 40.0, 100.0, 200.0, 300.0, 400.0, 500.0)
#: target pose of Table I [m, rad]: mean actuator stroke from home 84.06 mm
TABLE1_TARGET = (0.06, -0.05, 1.32, 0.12, -0.10, 0.15)
_D = math.radians
#: Table II targets [m, rad]: 1-2 inside the training workspace, 3-7 outside by up to 25 mm / 5 deg
TABLE2_TARGETS = (
    (0.040, -0.030, 1.200, _D(5.0), _D(-4.0), _D(8.0)),
    (-0.060, 0.050, 1.350, _D(-10.0), _D(6.0), _D(-12.0)),
    (0.115, 0.020, 1.250, _D(4.0), _D(2.0), _D(5.0)),
    (-0.020, -0.118, 1.150, _D(-3.0), _D(5.0), _D(0.0)),
    (0.050, 0.060, 1.300, _D(33.0), _D(0.0), _D(6.0)),
    (-0.080, 0.110, 1.220, _D(2.0), _D(-34.0), _D(-5.0)),
    (-0.1115, 0.1246, 1.0852, _D(10.3), _D(5.1), _D(10.2)),
)
#: the paper's Table I [mm]: K -> (ANN final MAE, RMSE, tracking MAE, RMSE, PINN final MAE, RMSE, tracking MAE, RMSE)
PAPER_TABLE1 = {
    5: (0.0032, 0.0032, 11.2399, 16.5196, 0.0031, 0.0031, 11.2140, 16.5029),
    20: (0.0007, 0.0007, 2.8293, 4.4609, 0.0006, 0.0006, 2.8206, 4.4536),
    40: (0.0003, 0.0003, 1.4147, 2.2423, 0.0001, 0.0001, 1.4103, 2.2384),
    100: (0.0001, 0.0001, 0.5659, 0.8982, 0.0, 0.0, 0.5641, 0.8966),
    200: (0.0001, 0.0001, 0.2829, 0.4492, 0.0001, 0.0001, 0.2820, 0.4484),
    300: (0.0001, 0.0001, 0.1886, 0.2995, 0.0001, 0.0001, 0.1880, 0.2989),
    400: (0.0001, 0.0001, 0.1415, 0.2246, 0.0001, 0.0001, 0.1410, 0.2242),
    500: (0.0025, 0.0032, 0.1259, 0.1870, 0.0009, 0.0009, 0.1134, 0.1807),
}
#: the paper's Table II [mm]: target -> (ANN MAE, RMSE, PINN MAE, RMSE); None = unstable
PAPER_TABLE2 = {
    1: (0.1303, 0.2234, 0.1302, 0.2224),
    2: (0.1040, 0.1780, 0.1038, 0.1780),
    3: (0.2641, 0.3795, 0.2619, 0.3795),
    4: (0.1575, 0.2186, 0.1555, 0.2169),
    5: (0.1865, 0.2777, 0.1850, 0.2764),
    6: (0.1831, 0.2695, 0.1818, 0.2684),
    7: (None, None, 0.3574, 0.4189),
}


def paper_config(K: float) -> PMPConfig:
    """The PMP settings of both tables at stiffness ``K`` (module docstring)."""
    return PMPConfig(K=K, dt=0.004, duration=6.0, tau=1.5, D=0.0, B_Q=0.02)


@dataclass(frozen=True)
class Row:
    """One schema on one (K, target): metrics [m], status, FK disagreement [m]."""

    schema: str
    K: float
    target: int
    status: str
    metrics: PMPMetrics
    fk_disagreement: float
    fk_same_mode: bool
    result: PMPResult | None


def run_row(
    name: str,
    schema: BodySchema,
    analytic: ClosedFormKinematics,
    robot: Robot,
    target_pose: torch.Tensor,
    K: float,
    target_index: int,
) -> Row:
    """One schema on one (K, target) of the paper's tables (module docstring): its metrics and the FK check."""
    q_t = analytic.q_a(target_pose)
    cfg = paper_config(K)
    home = torch.as_tensor(robot.home_pose)
    try:
        if schema is analytic:
            res = run_pmp(schema, q_t, home, cfg)
        else:  # learned J_inv, real (analytic-geometry) leg lengths in the spring: the paper's loop
            res = run_pmp(
                schema,
                q_t,
                home,
                replace(cfg, feedback="measured"),
                measure=lambda k, T: analytic.q_a(T),
                q0=analytic.q_a(home),
            )
    except PkpmpError as e:  # a schema too poor to start (its q_a at home leaves the stroke), or unstable K
        nan = np.full(1, np.nan)
        return Row(
            name, K, target_index, f"refused: {e}", PMPMetrics(nan, nan, nan, nan, nan, nan), np.nan, False, None
        )
    m = compute_metrics(res, analytic, schema=None if schema is analytic else schema, tracking_window=cfg.tau)
    x = fk_cross_check(robot, res)
    return Row(name, K, target_index, res.status[0], m, float(x.position_disagreement[0]), bool(x.same_mode[0]), res)


def table1(robot: Robot, schemas: dict[str, BodySchema], Ks: Sequence[float] = TABLE1_K) -> list[Row]:
    """Stiffness sweep to :data:`TABLE1_TARGET` for every schema (stability check on)."""
    analytic = ClosedFormKinematics(robot)
    T = torch.as_tensor(TABLE1_TARGET, dtype=torch.float64)
    return [run_row(n, s, analytic, robot, T, K, 1) for K in Ks for n, s in schemas.items()]


def table2(robot: Robot, schemas: dict[str, BodySchema], K: float = 300.0) -> list[Row]:
    """Seven targets at K = 300 (two inside, five outside the training workspace)."""
    analytic = ClosedFormKinematics(robot)
    return [
        run_row(n, s, analytic, robot, torch.as_tensor(T, dtype=torch.float64), K, i + 1)
        for i, T in enumerate(TABLE2_TARGETS)
        for n, s in schemas.items()
    ]


def _cell(row: Row, value: float, fmt: str = "9.4f") -> str:
    if row.status == "ok":
        return f"{value * 1e3:{fmt}}"
    return f"{'refused' if row.status.startswith('refused') else 'unstable':>9s}"


def format_table1(rows: list[Row]) -> str:
    names = list(dict.fromkeys(r.schema for r in rows))
    head = "K      " + "".join(f"| {n:^48s}" for n in names) + "| paper PINN (final MAE, track MAE, RMSE)"
    sub = "       " + "| final MAE final RMSE track MAE track RMSE settle s" * len(names)
    lines = ["Table I (mm; sps6_prototype, min-jerk 1.5 s, dt 4 ms)", head, sub]
    for K in dict.fromkeys(r.K for r in rows):
        cells = []
        for n in names:
            r = next(x for x in rows if x.K == K and x.schema == n)
            m = r.metrics
            st = f"{m.settling_time[0]:8.3f}" if np.isfinite(m.settling_time[0]) else "       -"
            cells.append(
                f"| {_cell(r, m.final_mae[0], '9.1e')} {_cell(r, m.final_rmse[0], '10.1e')} "
                f"{_cell(r, m.tracking_mae[0])} "
                f"{_cell(r, m.tracking_rmse[0])} {st}"
            )
        p = PAPER_TABLE1.get(int(K))
        paper = f"| {p[4]:.4f} {p[6]:.4f} {p[7]:.4f}" if p else ""
        lines.append(f"{K:<7g}" + "".join(cells) + paper)
    return "\n".join(lines)


def format_table2(rows: list[Row]) -> str:
    names = list(dict.fromkeys(r.schema for r in rows))
    lines = [
        "Table II (mm; K = 300, tracking over the 1.5 s reference)",
        "target " + "".join(f"| {n:^20s}" for n in names) + "| paper ANN MAE, PINN MAE",
        "       " + "|   MAE      RMSE    " * len(names),
    ]
    for t in dict.fromkeys(r.target for r in rows):
        cells = []
        for n in names:
            r = next(x for x in rows if x.target == t and x.schema == n)
            cells.append(f"| {_cell(r, r.metrics.tracking_mae[0])} {_cell(r, r.metrics.tracking_rmse[0])} ")
        p = PAPER_TABLE2[t]
        ann = "unstable" if p[0] is None else f"{p[0]:.4f}"
        lines.append(f"{t:<7d}" + "".join(cells) + f"| {ann}, {p[2]:.4f}")
    return "\n".join(lines)


@dataclass(frozen=True)
class OutsideErrors:
    """A schema's errors at Table II's five targets outside the training workspace (3-7), against the closed form:
    ``q_a`` RMSE and max [m], the median relative Frobenius error of ``J_inv``."""

    rmse: float
    max: float
    J_rel_error: float


def outside_errors(robot: Robot, schema: BodySchema) -> OutsideErrors:
    """:class:`OutsideErrors` of ``schema`` (a schema of ``sps6_prototype``, where Table II's targets are)."""
    if robot.name != "sps6_prototype":
        raise PkpmpError(f"Table II's targets are poses of sps6_prototype; this is {robot.name}")
    T = torch.as_tensor(TABLE2_TARGETS[2:], dtype=torch.float64)
    q_true, J_true = ClosedFormKinematics(robot).q_a_and_J_inv(T)
    q, J = schema.q_a_and_J_inv(T)
    e = (q - q_true).abs()
    J_rel = ((J - J_true).flatten(1).norm(dim=1) / J_true.flatten(1).norm(dim=1)).median()
    return OutsideErrors(float(e.pow(2).mean().sqrt()), float(e.max()), float(J_rel))
