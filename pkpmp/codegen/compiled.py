"""A compiled C export back in Python (ctypes): its loop, its kinematics as a body schema.

:func:`load_export` reads ``pkpmp_export.json``, refuses an export made for another geometry, builds
``libpkpmp.so`` if it is not there and loads it; :meth:`CompiledExport.run` calls ``pkpmp_run_full`` (the whole
motion in C), :meth:`CompiledExport.loop` the loop one period at a time (``pkpmp_loop_*``, what
:func:`pkpmp.bus.closed_loop.run_compiled_on_bus` closes on the drives); :class:`CompiledKinematics` is a
:class:`~pkpmp.kinematics.schema.BodySchema` whose ``q_a`` and ``J_inv`` (and one-pose kernel, warm-started on the
generic path) are the C ``pkpmp_kin``, so ``run_pmp`` can drive Python's engine with the C kinematics.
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

__all__ = ["C_STATUS", "CLoop", "CompiledExport", "CompiledKinematics", "export_config", "load_export", "run_pmp_c"]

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
        optional = ctypes.c_void_p  # a double* that may be NULL
        lib.pkpmp_kin.argtypes = [_DOUBLES, optional, _DOUBLES, _DOUBLES, optional, optional]
        lib.pkpmp_kin.restype = ctypes.c_int
        loop = ctypes.c_void_p  # a pkpmp_loop, allocated here (pkpmp_loop_size bytes)
        lib.pkpmp_loop_init.argtypes = [loop, _DOUBLES, _DOUBLES, optional]
        lib.pkpmp_loop_setpoint.argtypes = [loop, _DOUBLES]
        lib.pkpmp_loop_feedback.argtypes = [loop, optional]
        lib.pkpmp_loop_state.argtypes = [loop, _DOUBLES, _DOUBLES, _DOUBLES, _DOUBLES]
        for f in (lib.pkpmp_loop_init, lib.pkpmp_loop_setpoint, lib.pkpmp_loop_feedback):
            f.restype = ctypes.c_int
        lib.pkpmp_loop_state.restype = None
        self._lib = lib
        self.steps = int(round(meta.duration / meta.dt))
        self.n_aux = ctypes.c_int.in_dll(lib, "pkpmp_n_aux").value

    def kinematics(self, T: np.ndarray, Z: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``q_a (n_act,)``, ``J_inv (n_act, n_pose)`` of one pose [m, rad] and the warm start for the next call,
        by the C code (``pkpmp_kin``) from the warm start ``Z`` (default home's); NaN where it does not assemble."""
        q = np.empty(self.meta.n_act)
        J = np.empty(self.meta.n_act * self.meta.n_pose)
        Z_next = np.empty(self.n_aux)
        Z_in = None if Z is None else np.ascontiguousarray(Z, dtype=np.float64)
        self._lib.pkpmp_kin(np.ascontiguousarray(T, dtype=np.float64), None if Z_in is None else Z_in.ctypes.data,
                            q, J, Z_next.ctypes.data, None)  # fmt: skip
        return q, J.reshape(self.meta.n_pose, self.meta.n_act).T.copy(), Z_next  # CasADi's matrices: column-major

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

    def loop(self, q_target: np.ndarray, pose0: np.ndarray | None = None, q_drives: np.ndarray | None = None) -> CLoop:
        """The C loop one period at a time (``pkpmp_loop_*``) from ``pose0`` (default home) towards the actuator
        target, its reference starting at the drives' positions ``q_drives`` (default the model's at ``pose0``)."""
        return CLoop(self, q_target, self.robot.home_pose if pose0 is None else pose0, q_drives)


class CLoop:
    """One motion of the C loop driven a period at a time (``pkpmp_loop_setpoint``, ``pkpmp_loop_feedback``): what a
    controller closing the loop on its drives calls each period; :attr:`status` is pkpmp's status code."""

    def __init__(self, export: CompiledExport, q_target: np.ndarray, pose0: np.ndarray, q_drives: np.ndarray | None):
        self._lib, m = export._lib, export.meta
        self._buffer = ctypes.create_string_buffer(ctypes.c_int.in_dll(self._lib, "pkpmp_loop_size").value)
        self._L = ctypes.addressof(self._buffer)
        self._q = np.empty(m.n_act)
        self._out = (np.empty(m.n_pose), np.empty(m.n_act), np.empty(m.n_act), np.empty(m.n_pose))
        drives = None if q_drives is None else np.ascontiguousarray(q_drives, dtype=np.float64)
        self.status = 0
        if self._lib.pkpmp_loop_init(self._L, np.ascontiguousarray(pose0, dtype=np.float64),
                                     np.ascontiguousarray(q_target, dtype=np.float64),
                                     None if drives is None else drives.ctypes.data) != 0:  # fmt: skip
            self.status = 1  # the start pose does not assemble: "diverged: non-finite state"

    def setpoint(self) -> np.ndarray:
        """The next set-point ``(n_act,)`` (a copy; NaN where the next pose does not assemble: never send it)."""
        self._lib.pkpmp_loop_setpoint(self._L, self._q)
        return self._q.copy()

    def feedback(self, q_meas: np.ndarray | None) -> int:
        """Close the step with the drives' positions (``None``: model feedback); pkpmp's status code (0: go on)."""
        meas = None if q_meas is None else np.ascontiguousarray(q_meas, dtype=np.float64)
        self.status = self._lib.pkpmp_loop_feedback(self._L, None if meas is None else meas.ctypes.data)
        return self.status

    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Copies of the pose, actuator coordinates (the feedback's), and the last step's force and pose rate."""
        self._lib.pkpmp_loop_state(self._L, *self._out)
        T, q, F, dT = self._out
        return T.copy(), q.copy(), F.copy(), dT.copy()


class CompiledKinematics:
    """The export's C kinematics as a body schema (float64, CPU): for ``run_pmp`` and ``pkpmp move --backend c``."""

    def __init__(self, export: CompiledExport):
        self.export, self.robot = export, export.robot

    def pose_kernel(self) -> PoseKernel:
        """The C kinematics of one pose, warm-started from this kernel's previous call (the generic path)."""
        last: dict[str, np.ndarray | None] = {"Z": None}

        def kernel(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            q, J, Z = self.export.kinematics(T, last["Z"])
            if np.isfinite(q).all():
                last["Z"] = Z
            return q, J

        return kernel

    def q_a_and_J_inv(self, pose: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Each pose from home's warm start."""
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
        listed = {k: tuple(data[k]) for k in ("K", "D", "B_Q", "C")}
        if isinstance(data.get("admittance"), list):
            listed["admittance"] = tuple(data["admittance"])
        meta = CExport(**{**data, "pose_names": tuple(data["pose_names"]), **listed})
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


def export_config(m: CExport) -> PMPConfig:
    """The PMP settings an export was made with."""
    return PMPConfig(K=m.K, D=m.D, B_Q=m.B_Q, C=m.C, dt=m.dt, duration=m.duration, tau=m.tau, mapping=m.mapping,
                     admittance=m.admittance, dls_lambda=m.dls_lambda, divergence_factor=m.divergence_factor,
                     check_stability=m.check_stability)  # fmt: skip


def run_pmp_c(export: CompiledExport, target_pose: np.ndarray) -> PMPResult:
    """One motion from home to ``target_pose`` [m, rad] by the C loop, as a :class:`~pkpmp.pmp.engine.PMPResult`
    (the reference, targets and checks of :func:`~pkpmp.pmp.engine.plan_pmp` with the export's settings; the
    trajectory, forces, pose rates and status from C), so ``pkpmp move --backend c`` writes the same files.

    Raises:
        LimitError, ConfigError: as :func:`~pkpmp.pmp.engine.run_pmp` for the same target and settings.
    """
    cfg = export_config(export.meta)
    schema = CompiledKinematics(export)
    plan = plan_pmp(schema, pose0=torch.as_tensor(export.robot.home_pose), cfg=cfg,
                    target_pose=torch.as_tensor(target_pose, dtype=torch.float64))  # fmt: skip
    run = export.run(plan.q_target[0].numpy())

    def batch(x: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(x)[:, None]

    return PMPResult(plan.time, batch(run.pose), batch(run.q_a), plan.q_ref, batch(run.force), batch(run.pose_rate),
                     plan.q_target, (run.status,), np.array([run.valid_steps]), run.step_time, schema)  # fmt: skip
