"""A compiled C export back in Python (ctypes): its loop, and its kinematics as a body schema.

:func:`load_export` reads ``pkpmp_export.json``, refuses an export made for another geometry, builds
``libpkpmp.so`` if it is not there and loads it; :meth:`CompiledExport.run` calls ``pkpmp_run`` (the whole motion
in C), :class:`CompiledKinematics` is a :class:`~pkpmp.kinematics.schema.BodySchema` whose ``q_a`` and ``J_inv``
(and one-pose kernel) are the C ``pkpmp_kin``, so ``run_pmp`` can drive Python's engine with the C kinematics.
"""

from __future__ import annotations

import ctypes
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from pkpmp.codegen.export import CExport, build_export
from pkpmp.errors import InputFileError
from pkpmp.kinematics.schema import PoseKernel
from pkpmp.pmp.engine import PMPConfig, PMPResult, divergence_reason, plan_pmp
from pkpmp.robot.description import Robot

__all__ = ["C_STATUS", "CompiledExport", "CompiledKinematics", "load_export", "run_pmp_c"]

#: pkpmp_run's status codes as the arguments of pkpmp's guard (:func:`~pkpmp.pmp.engine.divergence_reason`)
C_STATUS = {1: (False, True, True, False), 2: (True, False, True, False), 3: (True, True, False, False),
            4: (True, True, True, True), 5: (True, True, True, False)}  # fmt: skip

_DOUBLES = np.ctypeslib.ndpointer(dtype=np.float64, flags="C_CONTIGUOUS")


@dataclass(frozen=True)
class CRun:
    """One motion of the C loop: ``time (S,)``, ``pose (S, n_pose)``, ``q_a (S, n_act)``, ``force (S, n_act)``,
    ``pose_rate (S, n_pose)``, pkpmp's status text, valid steps, wall time per step [s]."""

    time: np.ndarray
    pose: np.ndarray
    q_a: np.ndarray
    force: np.ndarray
    pose_rate: np.ndarray
    status: str
    valid_steps: int
    step_time: float


class CompiledExport:
    """A loaded export: :meth:`run` (``pkpmp_run``) and :meth:`kinematics` (``pkpmp_kin``) of one robot."""

    def __init__(self, robot: Robot, meta: CExport, library: Path):
        self.robot, self.meta, self.library = robot, meta, library
        lib = ctypes.CDLL(str(library))
        lib.pkpmp_run.argtypes = [_DOUBLES, _DOUBLES, _DOUBLES, _DOUBLES, ctypes.POINTER(ctypes.c_int)]
        lib.pkpmp_run.restype = ctypes.c_int
        lib.pkpmp_run_full.argtypes = [_DOUBLES, _DOUBLES, _DOUBLES, _DOUBLES, _DOUBLES, _DOUBLES,
                                       ctypes.POINTER(ctypes.c_int)]  # fmt: skip
        lib.pkpmp_run_full.restype = ctypes.c_int
        lib.pkpmp_kin.argtypes = [_DOUBLES, _DOUBLES, _DOUBLES]
        lib.pkpmp_kin.restype = ctypes.c_int
        self._lib = lib
        self.steps = int(round(meta.duration / meta.dt))

    def kinematics(self, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``q_a (n_act,)`` and ``J_inv (n_act, n_pose)`` of one pose [m, rad], by the C code."""
        q = np.empty(self.meta.n_act)
        J = np.empty(self.meta.n_act * self.meta.n_pose)
        self._lib.pkpmp_kin(np.ascontiguousarray(T, dtype=np.float64), q, J)
        return q, J.reshape(self.meta.n_pose, self.meta.n_act).T.copy()  # CasADi's matrices are column-major

    def run(self, q_target: np.ndarray, pose0: np.ndarray | None = None) -> CRun:
        """The whole motion in C (``pkpmp_run_full``) from ``pose0`` (default home) to the actuator target."""
        n, na, npo = self.steps + 1, self.meta.n_act, self.meta.n_pose
        traj_T, traj_q, traj_F, traj_dT = np.empty(n * npo), np.empty(n * na), np.empty(n * na), np.empty(n * npo)
        valid = ctypes.c_int(0)
        T0 = np.ascontiguousarray(self.robot.home_pose if pose0 is None else pose0, dtype=np.float64)
        t0 = time.perf_counter()
        code = self._lib.pkpmp_run_full(T0, np.ascontiguousarray(q_target, dtype=np.float64), traj_T, traj_q,
                                        traj_F, traj_dT, ctypes.byref(valid))  # fmt: skip
        seconds = time.perf_counter() - t0
        status = "ok" if code == 0 else f"diverged: {divergence_reason(*C_STATUS[code])} at step {valid.value + 1}"
        return CRun(np.arange(n) * self.meta.dt, traj_T.reshape(n, npo), traj_q.reshape(n, na), traj_F.reshape(n, na),
                    traj_dT.reshape(n, npo), status, valid.value, seconds / self.steps)  # fmt: skip


class CompiledKinematics:
    """The export's C kinematics as a body schema (float64, CPU): for ``run_pmp`` and ``pkpmp move --backend c``."""

    def __init__(self, export: CompiledExport):
        self.export, self.robot = export, export.robot

    def pose_kernel(self) -> PoseKernel:
        return self.export.kinematics

    def q_a_and_J_inv(self, pose: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        T = pose.detach().cpu().double().reshape(-1, self.robot.n_pose).numpy()
        out = [self.export.kinematics(t) for t in T]
        q = torch.as_tensor(np.stack([o[0] for o in out])).reshape(*pose.shape[:-1], self.robot.n_act)
        J = torch.as_tensor(np.stack([o[1] for o in out])).reshape(*pose.shape[:-1], self.robot.n_act, -1)
        return q.to(pose.dtype), J.to(pose.dtype)

    def q_a(self, pose: torch.Tensor) -> torch.Tensor:
        return self.q_a_and_J_inv(pose)[0]

    def J_inv(self, pose: torch.Tensor) -> torch.Tensor:
        return self.q_a_and_J_inv(pose)[1]


def load_export(folder: str | Path, robot: Robot) -> CompiledExport:
    """Load the C export in ``folder`` for ``robot``, building ``libpkpmp.so`` there if it is missing.

    Raises:
        InputFileError: not an export, or one made for another geometry (the message names both).
        ConfigError: no C compiler, or the build failed.
    """
    folder = Path(folder)
    try:
        data = json.loads((folder / "pkpmp_export.json").read_text())
        meta = CExport(**{**data, "pose_names": tuple(data["pose_names"]), **{k: tuple(data[k]) for k in
                                                                               ("K", "D", "B_Q", "C")}})  # fmt: skip
    except (OSError, ValueError, TypeError, KeyError) as e:
        raise InputFileError(f"{folder} is not a pkpmp C export (pkpmp_export.json: {e}); make one with pkpmp "
                             "export c ROBOT --out DIR") from None  # fmt: skip
    if meta.geometry_hash != robot.geometry_hash:
        raise InputFileError(f"the C export in {folder} was made for {meta.robot} (geometry {meta.geometry_hash}); "
                             f"this is {robot.name} (geometry {robot.geometry_hash}): export it again")  # fmt: skip
    library = folder / "libpkpmp.so"
    if not library.is_file():
        build_export(folder)
    return CompiledExport(robot, meta, library)


def run_pmp_c(export: CompiledExport, target_pose: np.ndarray) -> PMPResult:
    """One motion from home to ``target_pose`` [m, rad] by the C loop, as a :class:`~pkpmp.pmp.engine.PMPResult`
    (the reference, targets and checks of :func:`~pkpmp.pmp.engine.plan_pmp` with the export's settings; the
    trajectory, forces, pose rates and status from C), so ``pkpmp move --backend c`` writes the same files.

    Raises:
        LimitError, ConfigError: as :func:`~pkpmp.pmp.engine.run_pmp` for the same target and settings.
    """
    m = export.meta
    cfg = PMPConfig(K=m.K, D=m.D, B_Q=m.B_Q, C=m.C, dt=m.dt, duration=m.duration, tau=m.tau,
                    divergence_factor=m.divergence_factor, check_stability=m.check_stability)  # fmt: skip
    schema = CompiledKinematics(export)
    plan = plan_pmp(schema, pose0=torch.as_tensor(export.robot.home_pose), cfg=cfg,
                    target_pose=torch.as_tensor(target_pose, dtype=torch.float64))  # fmt: skip
    run = export.run(plan.q_target[0].numpy())

    def batch(x: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(x)[:, None]

    return PMPResult(plan.time, batch(run.pose), batch(run.q_a), plan.q_ref, batch(run.force), batch(run.pose_rate),
                     plan.q_target, (run.status,), np.array([run.valid_steps]), run.step_time, schema)  # fmt: skip
