"""Plots like the paper's Fig. 3 (motion) and Fig. 5 (leg-space tracking), written as PNG."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import numpy as np

from pkpmp.mechanism.coordinates import is_angular
from pkpmp.outputs import save_figure
from pkpmp.pmp.engine import PMPResult
from pkpmp.robot.description import Robot

__all__ = ["Tracking", "plot_motion", "plot_tracking"]


def _plt() -> ModuleType:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _scale(robot: Robot) -> tuple[float, str]:
    return (1e3, "mm") if robot.actuator_kind == "prismatic" else (180 / np.pi, "deg")


def plot_motion(
    result: PMPResult,
    robot: Robot,
    path: str | Path,
    sample: int = 0,
    force: bool = False,
) -> Path:
    """Fig. 3: platform height and actuator coordinates over time, and the final error per actuator.

    The final-error panel shows, per actuator, ``|q_target - q_ref(T_final)|`` (the PMP metrics' final error:
    where the motion ended, seen through the description's geometric schema) beside
    the schema's own residual ``|q_target - q_schema(T_final)|`` (what the schema believes; for the geometric
    schema the two are the same), in the actuators' unit."""
    plt = _plt()
    s, unit = _scale(robot)
    t = result.time.cpu().numpy()
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
    names = list(robot.pose_names)
    k = names.index("z") if "z" in names else 0  # the platform height, or the first task coordinate
    value = result.pose[:, sample, k].cpu().numpy()
    linear = not is_angular(names[k])
    ax[0].plot(t, value * 1e3 if linear else np.degrees(value))
    ax[0].set(
        xlabel="t [s]",
        ylabel=f"{robot.task.frame} {names[k]} [{'mm' if linear else 'deg'}]",
        title="platform height" if robot.legs and names[k] == "z" else f"task coordinate {names[k]}",
    )
    q = result.q_a[:, sample].cpu().numpy() * s
    qr = result.q_ref[:, sample].cpu().numpy() * s
    for i in range(robot.n_act):
        ax[1].plot(t, q[:, i], label=f"q{i + 1}")
        ax[1].plot(t, qr[:, i], "k:", lw=0.8)
    ax[1].set(xlabel="t [s]", ylabel=f"actuator [{unit}]", title="actuators (dotted: reference)")
    ax[1].legend(fontsize=7, ncol=2)
    import torch

    from pkpmp.kinematics.geometric import geometric_schema

    reference = geometric_schema(robot)
    target = result.q_target[sample].cpu().double().numpy()
    with torch.no_grad():
        seen = reference.q_a(result.final_pose[sample].cpu().double()[None])[0].numpy()
    own = np.abs(target - result.q_a[-1, sample].cpu().double().numpy()) * s
    err = np.abs(target - seen) * s
    x = np.arange(1, robot.n_act + 1)
    ax[2].bar(x - 0.2, err, 0.4, label="through the geometry (the metrics' final error)")
    ax[2].bar(x + 0.2, own, 0.4, label="the schema's own residual", color="0.7")
    ax[2].set(xlabel="actuator", ylabel=f"|q_target - q(T_final)| [{unit}]", title="final error")
    ax[2].legend(fontsize=7, loc="best")
    fig.tight_layout()
    return save_figure(fig, path, force=force)


@dataclass(frozen=True)
class Tracking:
    """One sample of a run as Fig. 5 draws it (a study's cell stores these): ``time (S,)`` [s], ``q_ref`` and
    ``q_a`` ``(S, n_act)``, ``q_target (n_act,)`` [m or rad]."""

    time: np.ndarray
    q_ref: np.ndarray
    q_a: np.ndarray
    q_target: np.ndarray

    @classmethod
    def of(cls, result: PMPResult, sample: int = 0) -> Tracking:
        """Sample ``sample`` of a run."""
        return cls(result.time.cpu().numpy(), result.q_ref[:, sample].cpu().numpy(),
                   result.q_a[:, sample].cpu().numpy(), result.q_target[sample].cpu().numpy())  # fmt: skip


def plot_tracking(
    results: Mapping[str, PMPResult | Tracking],
    robot: Robot,
    path: str | Path,
    band: float = 2e-5,
    actuator: int = 0,
    sample: int = 0,
    settling: dict[str, float] | None = None,
    title: str | None = None,
    force: bool = False,
) -> Path:
    """Fig. 5: one actuator against its reference for several schemas (runs, or their stored
    :class:`Tracking`), with the settling band."""
    plt = _plt()
    s, unit = _scale(robot)
    fig, ax = plt.subplots(figsize=(7, 3.8))
    runs = {k: v if isinstance(v, Tracking) else Tracking.of(v, sample) for k, v in results.items()}
    first = next(iter(runs.values()))
    ax.plot(first.time, first.q_ref[:, actuator] * s, "k:", label="reference")
    target = float(first.q_target[actuator]) * s
    for label, run in runs.items():
        ax.plot(run.time, run.q_a[:, actuator] * s, label=label)
        if settling and np.isfinite(settling.get(label, np.inf)):
            ax.axvline(settling[label], ls="--", lw=0.8)
    for sign in (-1, 1):
        ax.axhline(target + sign * band * s, color="0.6", ls=":", lw=0.8)
    ax.set(
        xlabel="t [s]",
        ylabel=f"q{actuator + 1} [{unit}]",
        title=(f"{title}: " if title else "") + f"leg-space tracking (band +-{band * s:g} {unit})",
    )
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path, force=force)
