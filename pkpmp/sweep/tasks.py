"""What one cell of a study does: the task kinds, their parameters and the metrics they record.

A task is pure: ``run(params) -> (metrics, files)``, where ``params`` is a complete, checked parameter
dict (:meth:`Task.check`), ``metrics`` a flat dict of numbers, flags and short strings (SI units: m, rad,
s; a ``_m`` / ``_s`` suffix says so) and ``files`` the cell's output files as bytes, written by the driver
(so a cell on another machine of a cluster returns them the same way). Every task seeds what it draws
from its parameters and runs torch on one thread, so the same cell gives the same record to the last
digit under every engine.

The kinds:

- ``pmp`` -- PMP motions of one robot to targets (given, or drawn in the workspace), scored like
  ``pkpmp move`` (final and tracking errors through the robot's geometry, CasADi FK of the final pose);
- ``paper`` -- one cell of the paper's Table I or II (:mod:`pkpmp.paper`): ``pkpmp reproduce`` runs these;
- ``train`` -- train a body schema (self-supervised) and evaluate it in and outside the workspace;
- ``calibrate`` -- identify a simulated true robot (:mod:`pkpmp.calibration.truth`) from noisy pairs;
- ``workspace`` -- the safe workspace of a robot (:func:`pkpmp.workspace.analyse_workspace`).
"""

from __future__ import annotations

import hashlib
import io
import math
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pkpmp.errors import ConfigError
from pkpmp.schemas import load_body_schema

__all__ = ["Parameter", "Task", "TASKS", "input_digests", "table2_metrics"]

Metrics = dict[str, Any]
Files = dict[str, bytes]


@dataclass(frozen=True)
class Parameter:
    """One parameter of a task: its default, its kind and what it means.

    ``kind`` is ``number``, ``integer``, ``text``, ``flag``, ``choice`` (one of ``choices``), ``pose`` (a list
    of numbers: m, and degrees for angles, as ``--target-pose``), ``robot`` (a bundled name or a file) or
    ``file`` (a path). ``None`` as default means "not given" (the task decides).
    """

    default: Any
    kind: str
    help: str
    lo: float | None = None
    hi: float | None = None
    choices: tuple[Any, ...] = ()

    def check(self, name: str, value: Any, folder: Path, source: str) -> Any:
        where = f"{source}: {name}"
        if value is None and self.default is None:
            return None
        if self.kind in ("number", "integer"):
            integral = self.kind == "integer"
            if isinstance(value, bool) or not isinstance(value, (int, float)) or (integral and value != int(value)):
                raise ConfigError(f"{where} must be {'an integer' if integral else 'a number'}; got {value!r}")
            if not math.isfinite(value):
                raise ConfigError(f"{where} must be finite; got {value!r}")
            if (self.lo is not None and value < self.lo) or (self.hi is not None and value > self.hi):
                raise ConfigError(f"{where} must be in [{self.lo:g}, {self.hi:g}]; got {value!r}")
            return int(value) if integral else float(value)
        if self.kind == "flag":
            if not isinstance(value, bool):
                raise ConfigError(f"{where} must be true or false; got {value!r}")
            return value
        if self.kind == "choice":
            if value not in self.choices:
                raise ConfigError(f"{where} must be one of {', '.join(map(str, self.choices))}; got {value!r}")
            return value
        if self.kind == "pose":
            ok = isinstance(value, list) and value and all(isinstance(v, (int, float)) for v in value)
            if not ok or not all(math.isfinite(v) for v in value):
                raise ConfigError(f"{where} must be a list of finite numbers (m, degrees for angles); got {value!r}")
            return [float(v) for v in value]
        if not isinstance(value, str) or not value:
            raise ConfigError(f"{where} must be a non-empty string; got {value!r}")
        if self.kind == "robot":
            from pkpmp.robot.designs import bundled_names
            from pkpmp.robot.loader import example_names

            if value in bundled_names() or value in example_names():
                return value
        if self.kind in ("robot", "file"):
            path = Path(value) if Path(value).is_absolute() else folder / value
            if not path.is_file():
                hint = " (or a bundled robot name: pkpmp check --list)" if self.kind == "robot" else ""
                raise ConfigError(f"{where}: no file {path}{hint}")
            return str(path.resolve())
        return value


@dataclass(frozen=True)
class Task:
    """A task kind: its parameters and the function that runs one cell."""

    name: str
    help: str
    parameters: dict[str, Parameter]
    run: Callable[[dict[str, Any]], tuple[Metrics, Files]] = field(repr=False)

    def defaults(self) -> dict[str, Any]:
        return {k: p.default for k, p in self.parameters.items()}

    def check(self, values: dict[str, Any], folder: Path, source: str) -> dict[str, Any]:
        """Every parameter checked, paths resolved against ``folder``; raises :class:`ConfigError`."""
        out = {k: self.parameters[k].check(k, values.get(k), folder, source) for k in self.parameters}
        check = _CROSS_CHECKS.get(self.name)
        if check is not None:
            check(out, source)
        return out


def input_digests(task: Task, params: dict[str, Any]) -> dict[str, str]:
    """SHA-256 of each file a cell reads (a robot or checkpoint given as a path): part of the cell's key, so
    an edited file is computed again."""
    out = {}
    for name, p in task.parameters.items():
        v = params.get(name)
        if p.kind in ("robot", "file") and isinstance(v, str) and Path(v).is_file():
            out[name] = hashlib.sha256(Path(v).read_bytes()).hexdigest()
    return out


def _load(params: dict[str, Any]) -> Any:
    from pkpmp.robot.loader import load_robot

    return load_robot(params["robot"])


def _npz(**arrays: Any) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


# ---------------------------------------------------------------- pmp


def _run_pmp(params: dict[str, Any]) -> tuple[Metrics, Files]:
    import torch

    from pkpmp.kinematics.geometric import geometric_schema
    from pkpmp.kinematics.sampling import sample_workspace
    from pkpmp.pmp import PMPConfig, compute_metrics, fk_cross_check, run_pmp

    robot = _load(params)
    cfg = PMPConfig(K=params["K"], D=params["D"], B_Q=params["B_Q"], dt=params["dt"], duration=params["duration"],
                    tau=params["tau"], mapping=params["mapping"], reference=params["reference"])  # fmt: skip
    if params["target"] is not None:
        T = np.array(params["target"], dtype=float)
        if len(T) != robot.n_pose:
            raise ConfigError(f"target needs {robot.n_pose} values {list(robot.pose_names)} (m, degrees for "
                              f"angles); got {len(T)}")  # fmt: skip
        T[robot.angular_coordinates] = np.radians(T[robot.angular_coordinates])
        T = T[None]
    else:
        T = sample_workspace(robot, params["targets"], seed=params["target_seed"])
    analytic = geometric_schema(robot)
    schema = load_body_schema(robot, params["schema"])
    safety = None
    if params["limits"]:
        from pkpmp.kinematics.safety import safety_model

        safety = safety_model(robot)
    res = run_pmp(schema, pose0=torch.as_tensor(robot.home_pose), cfg=cfg, target_pose=torch.as_tensor(T),
                  safety=safety)  # fmt: skip
    m = compute_metrics(res, analytic, tracking_window=cfg.tau)
    x = fk_cross_check(robot, res)
    with torch.no_grad():
        final_error = (analytic.q_a(res.pose[-1].double()) - res.q_target.double()).abs().amax(1).numpy()
    ok = np.array([s == "ok" for s in res.status])
    settled = m.settling_time[np.isfinite(m.settling_time)]
    metrics = {
        "pmp_status": "ok" if ok.all() else next(s for s in res.status if s != "ok"),
        "ok_fraction": float(ok.mean()),
        "final_error_max_m": float(np.nanmax(final_error)),
        "final_mae_m": float(np.nanmean(m.final_mae)),
        "tracking_rmse_m": float(np.nanmean(m.tracking_rmse)),
        "settling_time_s": float(settled.max()) if len(settled) == len(ok) else math.inf,
        "fk_disagreement_m": float(np.nanmax(x.position_disagreement)),
        "worst_conditioning": float(np.nanmin(res.conditioning)),
    }
    return metrics, {}


_PMP = {
    "robot": Parameter("stewart_sim", "robot", "a bundled robot name or a description file"),
    "schema": Parameter("analytic", "text", "analytic, or a checkpoint file (pkpmp train; .npz: calibrate)"),
    "target": Parameter(None, "pose", "a target pose [m, deg]; none: `targets` poses drawn in the workspace"),
    "targets": Parameter(8, "integer", "targets drawn in the workspace (one batched run)", 1, 100_000),
    "target_seed": Parameter(0, "integer", "seed of the drawn targets", 0, 2**31 - 1),
    "K": Parameter(100.0, "number", "actuator stiffness [1/s]", 0.0, 1e9),
    "D": Parameter(0.0, "number", "actuator damping", 0.0, 1e9),
    "B_Q": Parameter(0.0, "number", "pose damping", 0.0, 0.999),
    "dt": Parameter(0.004, "number", "time step [s]", 1e-6, 1.0),
    "duration": Parameter(3.0, "number", "horizon [s]", 1e-6, 1e6),
    "tau": Parameter(1.0, "number", "duration of the reference [s]", 1e-6, 1e6),
    "mapping": Parameter("admittance", "choice", "pose mapping", choices=("admittance", "transpose", "dls")),
    "reference": Parameter("min_jerk", "choice", "reference", choices=("min_jerk", "vtgs", "constant")),
    "limits": Parameter(True, "flag", "respect the robot's limits (pkpmp move's default; false: --no-limits)"),
}


# ---------------------------------------------------------------- paper


def _run_paper(params: dict[str, Any]) -> tuple[Metrics, Files]:
    import torch

    from pkpmp import paper
    from pkpmp.kinematics.closed_form import ClosedFormKinematics
    from pkpmp.robot.loader import load_robot

    robot = load_robot("sps6_prototype")
    analytic = ClosedFormKinematics(robot)
    name = params["schema"]
    # a second instance, as pkpmp.paper.table1/table2 receive it: the analytic row then runs the paper's loop
    # like the learned ones (measured feedback), and the tables agree with them to the last digit
    schema: Any = ClosedFormKinematics(robot)
    if name != "analytic":
        if params[f"{name.lower()}_checkpoint"]:
            schema = load_body_schema(robot, params[f"{name.lower()}_checkpoint"])
        else:
            from pkpmp.learn.cache import cached_schema
            from pkpmp.learn.train import RECIPES

            recipe = RECIPES[params["recipe"]].with_overrides(within_limits=False)  # as pkpmp reproduce trains
            schema, _, _ = cached_schema(robot, name.lower(), recipe, seed=params["seed"], progress=False)
    if params["table"] == 1:
        T, index = paper.TABLE1_TARGET, 1
    else:
        T, index = paper.TABLE2_TARGETS[params["target"] - 1], params["target"]
    row = paper.run_row(name, schema, analytic, robot, torch.as_tensor(T, dtype=torch.float64), params["K"], index)
    m = row.metrics
    metrics = {
        "pmp_status": row.status,
        "final_mae_m": float(m.final_mae[0]),
        "final_rmse_m": float(m.final_rmse[0]),
        "tracking_mae_m": float(m.tracking_mae[0]),
        "tracking_rmse_m": float(m.tracking_rmse[0]),
        "settling_time_s": float(m.settling_time[0]),
        "fk_disagreement_m": row.fk_disagreement,
        "fk_same_mode": row.fk_same_mode,
    }
    files = {}
    if row.result is not None:  # what Fig. 5 draws: every actuator against its reference, sample 0
        r = row.result
        files["tracking.npz"] = _npz(time=r.time.numpy(), q_ref=r.q_ref[:, 0].numpy(), q_a=r.q_a[:, 0].numpy(),
                                     q_target=r.q_target[0].numpy())  # fmt: skip
    return metrics, files


def _check_paper(p: dict[str, Any], source: str) -> None:
    if p["table"] == 1 and p["target"] != 1:
        raise ConfigError(f"{source}: Table I has one target (target 1); got target {p['target']}")


_PAPER = {
    "table": Parameter(1, "choice", "the paper's table: 1 (K sweep) or 2 (seven targets)", choices=(1, 2)),
    "schema": Parameter("analytic", "choice", "ANN, PINN or analytic", choices=("ANN", "PINN", "analytic")),
    "K": Parameter(300.0, "number", "actuator stiffness [1/s]", 0.0, 1e9),
    "target": Parameter(1, "integer", "Table II's target (1-7); 1 for Table I", 1, 7),
    "recipe": Parameter(
        "default", "choice", "training recipe of a cached schema", choices=("quick", "demo", "default", "paper")
    ),  # fmt: skip
    "seed": Parameter(0, "integer", "training seed of a cached schema", 0, 2**31 - 1),
    "ann_checkpoint": Parameter(None, "file", "the ANN's checkpoint instead of the cached one"),
    "pinn_checkpoint": Parameter(None, "file", "the PINN's checkpoint instead of the cached one"),
}


# ---------------------------------------------------------------- train


def table2_metrics(robot: Any, schema: Any) -> Metrics:
    """The paper's Table II with one learned schema (its loop: learned ``J_inv``, real leg lengths), and its
    ``q_a`` / ``J_inv`` errors at the five targets outside the training workspace (3-7)."""
    from pkpmp import paper

    rows = paper.table2(robot, {"learned": schema})
    outside = paper.outside_errors(robot, schema)
    ok = [r for r in rows if r.status == "ok"]
    out: Metrics = {
        "ood_rmse": outside.rmse,
        "ood_max": outside.max,
        "ood_J_rel": outside.J_rel_error,
        "table2_stable": len(ok),
        "table2_final_mae_max": max(float(r.metrics.final_mae[0]) for r in ok) if ok else math.nan,
        "table2_tracking_mae_mean": float(np.mean([r.metrics.tracking_mae[0] for r in ok])) if ok else math.nan,
    }
    for r in rows:  # the status without its explanation and step ("diverged: oscillating", "refused: ...")
        out[f"target{r.target}"] = r.status.split(" (")[0].split(" at step")[0][:60]
        out[f"target{r.target}_final_mae"] = float(r.metrics.final_mae[0])
        out[f"target{r.target}_tracking_mae"] = float(r.metrics.tracking_mae[0])
    return out


def _run_train(params: dict[str, Any]) -> tuple[Metrics, Files]:
    from pkpmp.learn import RECIPES, build_model, evaluate_schema, save_schema, train_schema

    robot = _load(params)
    overrides = {k: params[k] for k in ("epochs", "n_samples", "jac_weight", "lr", "batch_size", "weight_decay",
                                        "jac_fraction")}  # fmt: skip
    recipe = RECIPES[params["recipe"]].with_overrides(**overrides)
    t0 = time.perf_counter()
    if params["model"] == "pinn_geometry":  # geometry first (from the labels), then a residual network
        from pkpmp.learn.data import self_supervised_dataset
        from pkpmp.learn.geometry import train_geometry_schema

        data = self_supervised_dataset(robot, recipe.n_samples, seed=params["seed"], within_limits=recipe.within_limits)
        result = train_geometry_schema(robot, data, seed=params["seed"], residual_epochs=recipe.epochs)
    else:
        model = build_model(robot, params["model"], seed=params["seed"])
        result = train_schema(robot, model, recipe, seed=params["seed"], progress=False)
    seconds = time.perf_counter() - t0
    inside = evaluate_schema(robot, result.model, n=params["eval_poses"], seed=params["seed"] + 1)
    outside = evaluate_schema(robot, result.model, n=params["eval_poses"], seed=params["seed"] + 1, band=params["band"])
    with tempfile.TemporaryDirectory() as tmp:
        path = save_schema(result, Path(tmp) / "schema.pt")
        checkpoint = path.read_bytes()
    metrics = {
        "val_rmse": result.val_rmse,
        "val_max": result.val_max,
        "train_seconds": seconds,
        "inside_rmse": inside.rmse,
        "inside_max": inside.max,
        "inside_J_rel": inside.J_rel_error,
        "outside_rmse": outside.rmse,
        "outside_max": outside.max,
        "outside_J_rel": outside.J_rel_error,
    }
    if params["table2"]:
        if robot.name != "sps6_prototype":
            raise ConfigError(f"table2 runs the paper's Table II, on sps6_prototype; this is {robot.name}")
        metrics.update(table2_metrics(robot, result.model))
    return metrics, {"schema.pt": checkpoint}


_TRAIN = {
    "robot": Parameter("sps6_prototype", "robot", "a bundled robot name or a description file"),
    "model": Parameter(
        "pinn",
        "choice",
        "the schema (ann_paper, pinn_paper: the paper's raw-input networks; pinn_geometry: learnable geometry)",
        choices=("ann", "pinn", "legwise", "ann_paper", "pinn_paper", "pinn_geometry"),
    ),  # fmt: skip
    "recipe": Parameter("quick", "choice", "training recipe", choices=("quick", "demo", "default", "paper")),
    "seed": Parameter(0, "integer", "training seed (data, initialisation, batches)", 0, 2**31 - 1),
    "epochs": Parameter(None, "integer", "epochs instead of the recipe's", 1, 1_000_000),
    "n_samples": Parameter(None, "integer", "self-supervised poses instead of the recipe's", 10, 100_000_000),
    "jac_weight": Parameter(None, "number", "weight of the J_inv term instead of the recipe's", 0.0, 1e6),
    "lr": Parameter(None, "number", "learning rate instead of the recipe's", 1e-12, 10.0),
    "batch_size": Parameter(None, "integer", "batch size instead of the recipe's", 1, 1_000_000),
    "weight_decay": Parameter(None, "number", "weight decay instead of the recipe's", 0.0, 1.0),
    "jac_fraction": Parameter(
        None, "number", "share of each batch the J_inv term sees instead of the recipe's", 1e-6, 1.0
    ),  # fmt: skip
    "table2": Parameter(False, "flag", "also run the paper's Table II with the schema (sps6_prototype)"),
    "eval_poses": Parameter(2000, "integer", "poses of each evaluation (in, and outside the workspace)", 1, 10**7),
    "band": Parameter(0.1, "number", "the outside band, as a fraction of the workspace's half-range", 1e-6, 10.0),
}


# ---------------------------------------------------------------- calibrate


def _run_calibrate(params: dict[str, Any]) -> tuple[Metrics, Files]:
    import torch

    from pkpmp.calibration import identify
    from pkpmp.calibration.truth import NON_GEOMETRIC, simulated_truth
    from pkpmp.kinematics.geometric import geometric_schema
    from pkpmp.kinematics.sampling import sample_workspace

    robot = _load(params)
    truth = simulated_truth(robot, seed=params["truth_seed"])
    extra: dict[str, Any] = NON_GEOMETRIC if params["non_geometric"] else {}
    poses, q = truth.measure(params["poses"], seed=params["measure_seed"], position_noise=params["position_noise"],
                             orientation_noise=params["orientation_noise"], **extra)  # fmt: skip
    T_test = torch.as_tensor(sample_workspace(robot, params["test_poses"], seed=params["measure_seed"] + 98))
    q_test = truth.reported_q_a(T_test.numpy(), **extra)
    t0 = time.perf_counter()
    cal = identify(robot, poses, q, holdout=params["holdout"], seed=params["measure_seed"])
    seconds = time.perf_counter() - t0

    def rms(schema: Any) -> float:
        e = schema.q_a(T_test).detach().numpy() - q_test
        ok = np.isfinite(e).all(1)
        return float(np.sqrt(np.mean(e[ok] ** 2)))

    z = (cal.values - truth.true_values(cal.parameters)) / cal.sigma
    metrics = {
        "parameters": len(cal.parameters),
        "condition": cal.condition,
        "heldout_rms": cal.heldout_after,
        "vs_truth_rms": rms(geometric_schema(cal.calibrated_robot())),
        "nominal_vs_truth_rms": rms(geometric_schema(robot)),
        "within_3_sigma": float(np.mean(np.abs(z) < 3)),
        "seconds": seconds,
    }
    return metrics, {}


_CALIBRATE = {
    "robot": Parameter("stewart_sim", "robot", "a bundled robot name or a description file"),
    "truth_seed": Parameter(0, "integer", "seed of the simulated true robot", 0, 2**31 - 1),
    "poses": Parameter(200, "integer", "measured pairs", 2, 10**6),
    "measure_seed": Parameter(1, "integer", "seed of the measurement poses and noise", 0, 2**31 - 1),
    "position_noise": Parameter(1e-5, "number", "tracker noise of positions [m]", 0.0, 1.0),
    "orientation_noise": Parameter(2e-5, "number", "tracker noise of angles [rad]", 0.0, 1.0),
    "non_geometric": Parameter(False, "flag", "add the screw-lead error and compliance of benchmarks/calibration"),
    "holdout": Parameter(0.2, "number", "share of the pairs held out", 0.0, 0.9),
    "test_poses": Parameter(200, "integer", "fresh poses where the result is compared with the truth", 1, 10**6),
}


# ---------------------------------------------------------------- workspace


def _run_workspace(params: dict[str, Any]) -> tuple[Metrics, Files]:
    from pkpmp.workspace import analyse_workspace

    robot = _load(params)
    a = analyse_workspace(robot, samples=params["samples"], grid=params["grid"], widen=params["widen"],
                          seed=params["seed"])  # fmt: skip
    metrics = {
        "safe_fraction": a.safe_fraction,
        "position_volume": a.position_volume,
        "orientation_area_rad2": a.orientation_area,
        "limiting": a.limiting[0][0] if a.limiting else "",
    }
    return metrics, {}


_WORKSPACE = {
    "robot": Parameter("stewart_sim", "robot", "a bundled robot name or a description file"),
    "samples": Parameter(None, "integer", "random poses (default: the robot's)", 1, 10**7),
    "grid": Parameter(None, "integer", "grid points per axis (default: the robot's)", 2, 401),
    "widen": Parameter(1.0, "number", "sampled box beyond the workspace, fraction of its width", 0.0, 100.0),
    "seed": Parameter(0, "integer", "seed of the samples", 0, 2**31 - 1),
}

_CROSS_CHECKS: dict[str, Callable[[dict[str, Any], str], None]] = {"paper": _check_paper}

#: the task kinds, by name
TASKS: dict[str, Task] = {
    t.name: t
    for t in (
        Task("pmp", "PMP motions of one robot to targets, scored like pkpmp move", _PMP, _run_pmp),
        Task("paper", "one cell of the paper's Table I or II (pkpmp reproduce)", _PAPER, _run_paper),
        Task("train", "train a body schema and evaluate it in and outside the workspace", _TRAIN, _run_train),
        Task("calibrate", "identify a simulated true robot from noisy pairs", _CALIBRATE, _run_calibrate),
        Task("workspace", "the safe workspace of a robot", _WORKSPACE, _run_workspace),
    )
}
