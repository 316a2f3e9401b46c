"""Trajectory files: PMP results written to CSV and NPZ (units and the robot's geometry hash in the
header), and read back for streaming with every claim checked.

Writers go through :func:`pkpmp.outputs.atomic_write` (complete files or none; never over a file
pkpmp did not write). :func:`read_trajectory` accepts pkpmp's own files and hand-made ones with the
documented columns (``t``, ``q1 .. qn``; CSV comma-separated), and refuses a file for another robot
(geometry hash, when the file carries one), a time column that is not finite and strictly
increasing, or a period that changes by more than :data:`PERIOD_TOLERANCE` (relative).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pkpmp.errors import InputFileError
from pkpmp.inputs import read_csv_table, read_npz
from pkpmp.mechanism.coordinates import coordinate_unit
from pkpmp.outputs import atomic_write
from pkpmp.pmp.engine import PMPResult
from pkpmp.robot.description import Robot
from pkpmp.validation import integer

__all__ = ["PERIOD_TOLERANCE", "Trajectory", "trajectory_columns", "write_csv", "write_npz", "read_trajectory"]

#: largest relative deviation of a step from the median period accepted in a trajectory file
#: (CSV times are written with 12 significant digits: ~1e-9 relative for a 4 ms step at 1,000 s)
PERIOD_TOLERANCE = 1e-6


def trajectory_columns(robot: Robot) -> list[tuple[str, str]]:
    """``(name, unit)`` of every CSV column."""
    au = [a.unit for a in robot.actuators]
    cols = [("t", "s"), ("sample", "1")]
    cols += [(n, coordinate_unit(n)) for n in robot.pose_names]
    cols += [(f"q{i + 1}", u) for i, u in enumerate(au)]
    cols += [(f"q_ref{i + 1}", u) for i, u in enumerate(au)]
    cols += [(f"F{i + 1}", f"{u}/s") for i, u in enumerate(au)]
    cols += [("cond", "1")]  # sigma_min / sigma_max of the run's J_inv (PMPResult.conditioning)
    return cols


def write_csv(result: PMPResult, robot: Robot, path: str | Path, force: bool = False) -> Path:
    """One row per (time step, sample); the first line names the robot, its geometry hash and the
    unit of each column, the second the columns (both as ``#`` comments, so ``numpy.loadtxt`` reads
    the file as it is).

    Raises:
        OutputError: ``path`` exists and pkpmp did not write it (without ``force``), or cannot be written.
    """
    path = Path(path)
    steps, B = result.pose.shape[:2]
    t = np.repeat(result.time.cpu().numpy(), B)
    sample = np.tile(np.arange(B), steps)
    data = np.column_stack(
        [
            t,
            sample,
            result.pose.cpu().numpy().reshape(-1, robot.n_pose),
            result.q_a.cpu().numpy().reshape(-1, robot.n_act),
            result.q_ref.cpu().numpy().reshape(-1, robot.n_act),
            result.force.cpu().numpy().reshape(-1, robot.n_act),
            result.conditioning.reshape(-1),
        ]
    )
    cols = trajectory_columns(robot)
    header = (
        f"pkpmp PMP trajectory of {robot.name} (geometry {robot.geometry_hash}); units: "
        + ", ".join(f"{n} [{u}]" for n, u in cols)
        + "\n"
        + ",".join(n for n, _ in cols)
    )
    with atomic_write(path, "w", force=force) as f:
        np.savetxt(f, data, delimiter=",", header=header, comments="# ", fmt="%.12g")
    return path


def write_npz(result: PMPResult, robot: Robot, path: str | Path, force: bool = False) -> Path:
    """Arrays ``time (S,)``, ``pose (S, B, n_pose)``, ``q_a``, ``q_ref``, ``force``, ``pose_rate``,
    ``conditioning (S, B)``, ``q_target (B, n_act)``, ``status (B,)`` and a JSON ``units`` string
    (with the robot's name and geometry hash).

    Raises:
        OutputError: as :func:`write_csv`.
    """
    path = Path(path)
    units = {
        "time": "s",
        "pose": [u for _, u in trajectory_columns(robot)[2 : 2 + robot.n_pose]],
        "q_a": [a.unit for a in robot.actuators],
        "robot": robot.name,
        "geometry_hash": robot.geometry_hash,
    }
    with atomic_write(path, "wb", force=force) as f:
        np.savez(
            f,
            time=result.time.cpu().numpy(),
            pose=result.pose.cpu().numpy(),
            q_a=result.q_a.cpu().numpy(),
            q_ref=result.q_ref.cpu().numpy(),
            force=result.force.cpu().numpy(),
            pose_rate=result.pose_rate.cpu().numpy(),
            conditioning=result.conditioning,
            q_target=result.q_target.cpu().numpy(),
            status=np.array(result.status),
            units=json.dumps(units),
        )
    return path


@dataclass(frozen=True)
class Trajectory:
    """One sample's set-point trajectory read from a file.

    Attributes:
        time: ``(steps,)`` [s], strictly increasing with a constant period.
        q_a: ``(steps, n_act)`` actuator coordinates [m or rad] (finite; stroke and velocity are
            checked by the streamer, which knows the drives' limits).
        dt: the period [s].
        geometry_hash: the robot geometry the file was made for, or ``None`` if it does not say.
    """

    time: np.ndarray
    q_a: np.ndarray
    dt: float
    geometry_hash: str | None


def _check_robot(robot: Robot, name: str, digest: str | None) -> None:
    if digest is not None and digest != robot.geometry_hash:
        raise InputFileError(
            f"{name} was made for another robot (geometry {digest}); this is {robot.name} (geometry "
            f"{robot.geometry_hash}): make the trajectory for this robot with pkpmp move"
        )


def read_trajectory(robot: Robot, path: str | Path, sample: int = 0) -> Trajectory:
    """Read one sample of a trajectory file (``.npz`` or ``.csv``, as written by :func:`write_npz` /
    :func:`write_csv`, or made by hand with columns ``t, q1 .. qn``) and check what it claims.

    Raises:
        InputFileError: missing, damaged or foreign file; a trajectory for another robot; a sample that
            does not exist; fewer than 2 steps; non-finite values; time not strictly increasing or a
            period that changes mid-way.
    """
    path = Path(path)
    name = path.name
    n = robot.n_act
    sample = integer("--sample", sample, lo=0)
    suffix = path.suffix.lower()
    if suffix == ".npz":
        z = read_npz(path, "trajectory", ("time", "q_a"))
        digest = None
        if "units" in z:
            try:
                digest = json.loads(str(z["units"])).get("geometry_hash")
            except (ValueError, AttributeError):
                digest = None
        _check_robot(robot, name, digest)
        q, t = np.asarray(z["q_a"]), np.asarray(z["time"])
        if q.ndim == 3:
            if not sample < q.shape[1]:
                raise InputFileError(f"{name} holds {q.shape[1]} sample(s); --sample {sample} does not exist")
            q = q[:, sample]
        elif sample != 0:
            raise InputFileError(f"{name} holds one sample; --sample {sample} does not exist")
        if q.ndim != 2 or q.shape[1] != n or t.ndim != 1 or len(t) != len(q):
            raise InputFileError(
                f"{name}: q_a must be (steps, {n}) or (steps, samples, {n}) with time (steps,) for {robot.name}; "
                f"got q_a {q.shape} and time {t.shape}"
            )
        if not (np.issubdtype(q.dtype, np.number) and np.issubdtype(t.dtype, np.number)):
            raise InputFileError(f"{name}: time and q_a must be numeric arrays")
        q, t = q.astype(float), t.astype(float)
    elif suffix == ".csv":
        table = read_csv_table(path, "trajectory", header_hint="t,")
        found = (re.search(r"\(geometry ([0-9a-f]{16})\)", c) for c in table.comments)
        digest = next((m.group(1) for m in found if m), None)
        _check_robot(robot, name, digest)
        need = ["t"] + [f"q{i + 1}" for i in range(n)]
        missing = [c for c in need if c not in table.columns]
        if missing:
            raise InputFileError(f"{name}: a CSV trajectory of {robot.name} needs columns {need}; missing {missing}")
        rows = np.ones(len(table.data), dtype=bool)
        if "sample" in table.columns:
            rows = table.column("sample") == sample
            if not rows.any():
                raise InputFileError(f"{name} has no rows of sample {sample}")
        elif sample != 0:
            raise InputFileError(f"{name} holds one sample; --sample {sample} does not exist")
        t = table.column("t")[rows]
        q = table.data[rows][:, [table.columns.index(c) for c in need[1:]]]
    else:
        raise InputFileError(
            f"{name}: unknown trajectory format {path.suffix!r}; use .npz or .csv (pkpmp move writes both)"
        )
    if len(t) < 2:
        raise InputFileError(f"{name}: a trajectory needs at least 2 steps, found {len(t)}")
    bad = ~(np.isfinite(t) & np.isfinite(q).all(-1))
    if bad.any():
        raise InputFileError(f"{name}: steps {np.flatnonzero(bad)[:5].tolist()} contain non-finite values")
    step = np.diff(t)
    if not (step > 0).all():
        k = int(np.argmax(step <= 0))
        raise InputFileError(
            f"{name}: time is not strictly increasing (t[{k + 1}] = {t[k + 1]:g} s after t[{k}] = {t[k]:g} s)"
        )
    changed = np.abs(step - step[0]) > PERIOD_TOLERANCE * step[0]
    if changed.any():
        k = int(np.argmax(changed))
        raise InputFileError(
            f"{name}: the period changes at step {k + 1} ({step[k]:.9g} s after {step[0]:.9g} s); streaming needs "
            f"a constant period (within {PERIOD_TOLERANCE:g} relative)"
        )
    return Trajectory(t, q, float(np.mean(step)), digest)
