"""References (time bases and primitives) for the PMP engine, on a time grid.

Actuator-space references return ``(q_ref, dq_ref)`` with shape ``(steps, ..., n_act)``:

- :func:`min_jerk_reference` -- ``q0 + s(t) (q_T - q0)`` with the minimum-jerk time base
  ``s`` of the paper's Eq. 7-8 (:func:`min_jerk`);
- :func:`vtgs_reference` -- the virtual-trajectory variant: a virtual target pulled towards
  the goal by the terminal-attractor gain, integrated with the engine's explicit Euler;
- :func:`constant_reference` -- the goal itself (no time base).

:func:`terminal_attractor_gain` is Morasso's time base ``Gamma(t) = s'/(1 - s)`` with its
singular end guarded. Pose-space primitives (:func:`pose_primitive`, :func:`primitive_sequence`)
give ``(T_ref, dT_ref)``; :func:`pose_reference_to_actuator` maps them through a schema.
"""

from __future__ import annotations

import math
from typing import Literal

import torch

from pkpmp.errors import ConfigError
from pkpmp.kinematics.schema import BodySchema

__all__ = [
    "min_jerk",
    "min_jerk_reference",
    "constant_reference",
    "terminal_attractor_gain",
    "vtgs_reference",
    "PRIMITIVES",
    "pose_primitive",
    "primitive_sequence",
    "pose_reference_to_actuator",
]


def _check_tau(tau: float) -> None:
    if not (isinstance(tau, (int, float)) and math.isfinite(tau) and tau > 0):
        raise ConfigError(f"duration tau must be a positive number of seconds, got {tau!r}")


def min_jerk(t: torch.Tensor, tau: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Normalised minimum-jerk time base ``s(t)`` and ``ds/dt`` [1/s], held at 1 and 0 after ``tau``.

    ``s = 10 r^3 - 15 r^4 + 6 r^5``, ``ds/dt = (30 r^2 - 60 r^3 + 30 r^4) / tau`` with
    ``r = clamp(t / tau, 0, 1)`` (the clamp defines the time base outside ``[0, tau]``).
    """
    _check_tau(tau)
    r = (t / tau).clamp(0.0, 1.0)
    s = r**3 * (10 - 15 * r + 6 * r**2)
    ds = r**2 * (30 - 60 * r + 30 * r**2) / tau
    return s, ds


def _broadcast_time(x: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    return x.reshape((-1,) + (1,) * like.dim())


def min_jerk_reference(
    q0: torch.Tensor, q_target: torch.Tensor, t: torch.Tensor, tau: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """``q_ref (steps, ..., n_act)`` and ``dq_ref`` from ``q0`` to ``q_target`` over ``tau`` [s].

    Args:
        q0: ``(..., n_act)`` start actuator coordinates.
        q_target: ``(..., n_act)`` goal actuator coordinates.
        t: ``(steps,)`` time grid [s].
    """
    s, ds = min_jerk(t, tau)
    delta = q_target - q0
    return q0 + _broadcast_time(s, delta) * delta, _broadcast_time(ds, delta) * delta


def constant_reference(q_target: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The target itself at every step (no time base), zero rate."""
    q = q_target.expand(len(t), *q_target.shape)
    return q, torch.zeros_like(q)


def terminal_attractor_gain(t: torch.Tensor, tau: float, dt: float) -> torch.Tensor:
    """Morasso's terminal-attractor gain ``Gamma(t) = s'(t) / (1 - s(t))`` [1/s], guarded.

    ``Gamma`` grows without bound as ``s -> 1`` (finite-time arrival). The guard caps it at
    ``1 / dt`` so that one explicit Euler step of ``x' = Gamma (x_T - x)`` never passes the
    target; after ``tau`` the gain stays at the cap (the attractor holds the target).
    """
    _check_tau(tau)
    if not dt > 0:
        raise ConfigError(f"dt must be positive, got {dt}")
    s, ds = min_jerk(t, tau)
    cap = 1.0 / dt
    one_minus = 1.0 - s
    gamma = torch.where(one_minus > ds * dt, ds / one_minus.clamp_min(1e-300), torch.full_like(s, cap))
    return torch.minimum(gamma, torch.full_like(gamma, cap))


def vtgs_reference(
    q0: torch.Tensor, q_target: torch.Tensor, t: torch.Tensor, tau: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Virtual trajectory: ``q_v' = Gamma(t) (q_T - q_v)``, integrated by explicit Euler on ``t``.

    In continuous time this reproduces the minimum-jerk path exactly; the discrete version
    lags it by one step and lands on the target in finite time (the guard of
    :func:`terminal_attractor_gain` makes the last step exact).
    """
    dt = float(t[1] - t[0]) if len(t) > 1 else 1.0
    gamma = terminal_attractor_gain(t, tau, dt)
    qv = torch.empty(len(t), *q0.shape, dtype=q0.dtype, device=q0.device)
    dqv = torch.empty_like(qv)
    q = q0.clone()
    for k in range(len(t)):
        qv[k] = q
        dqv[k] = gamma[k] * (q_target - q)
        q = q + dqv[k] * dt
    return qv, dqv


# --- pose-space oscillatory primitives ----------------------------------------------------
PRIMITIVES = {
    "A": "coupled x + pitch",
    "B": "coupled y + roll",
    "C": "heave z",
    "D": "edge rolling: x, y on a circle with roll, pitch tilting towards it",
}


def _wave(phase: torch.Tensor, kind: str) -> tuple[torch.Tensor, torch.Tensor]:
    """Unit wave and its derivative w.r.t. phase [1/rad]; both start at 0."""
    if kind == "sine":
        return torch.sin(phase), torch.cos(phase)
    if kind == "triangle":
        # 0 -> 1 -> 0 -> -1 -> 0 over one cycle (2 pi), piecewise linear.
        x = torch.remainder(phase / (2 * math.pi) + 0.25, 1.0)
        w = 1.0 - 4.0 * torch.abs(x - 0.5)
        dw = torch.where(x < 0.5, 4.0, -4.0).to(phase.dtype) / (2 * math.pi)
        return w, dw
    raise ConfigError(f"wave must be 'sine' or 'triangle', got {kind!r}")


def pose_primitive(
    name: str,
    center: torch.Tensor,
    t: torch.Tensor,
    duration: float,
    amplitude: tuple[float, ...],
    wave: Literal["sine", "triangle"] = "sine",
    cycles: float = 1.0,
) -> tuple[torch.Tensor, torch.Tensor]:
    """One oscillatory primitive around ``center`` (6-DoF pose) over ``duration`` [s].

    Args:
        name: ``"A"`` (x [m] + pitch [rad]), ``"B"`` (y + roll), ``"C"`` (z), ``"D"`` (edge
            rolling: radius [m], tilt [rad]); see :data:`PRIMITIVES`.
        center: ``(6,)`` pose about which the platform moves.
        t: ``(steps,)`` time grid starting at 0 [s].
        amplitude: per coordinate of the primitive (2 values for A, B, D; 1 for C).
        wave: ``"sine"`` or ``"triangle"``.
        cycles: number of cycles (``0.5`` a half cycle, ...) over ``duration``.

    Returns:
        ``T_ref (steps, 6)`` and ``dT_ref`` [m/s, rad/s].
    """
    _check_tau(duration)
    need = {"A": 2, "B": 2, "C": 1, "D": 2}
    if name not in need:
        valid = ", ".join(f"{k} ({v})" for k, v in PRIMITIVES.items())
        raise ConfigError(f"unknown primitive {name!r}; valid: {valid}")
    if len(amplitude) != need[name]:
        raise ConfigError(f"primitive {name} needs {need[name]} amplitude(s), got {len(amplitude)}")
    omega = 2 * math.pi * cycles / duration
    phase = omega * t.clamp(0.0, duration)
    moving = (t <= duration).to(t.dtype)
    T = center.expand(len(t), 6).clone()
    dT = torch.zeros_like(T)
    if name == "D":
        r, tilt = amplitude
        c, s = torch.cos(phase) - 1.0, torch.sin(phase)  # start at the centre: (cos - 1, sin)
        dc, ds = -torch.sin(phase), torch.cos(phase)
        # x, y on a circle of radius r through the centre; the platform tilts towards the motion.
        for idx, a, f, df in ((0, r, c, dc), (1, r, s, ds), (3, -tilt, s, ds), (4, tilt, -c, -dc)):
            T[:, idx] += a * f
            dT[:, idx] = a * df * omega * moving
        return T, dT
    w, dw = _wave(phase, wave)
    coords = {"A": (0, 4), "B": (1, 3), "C": (2,)}[name]
    for idx, a in zip(coords, amplitude):
        T[:, idx] += a * w
        dT[:, idx] = a * dw * omega * moving
    return T, dT


def primitive_sequence(
    names: str,
    start: torch.Tensor,
    dt: float,
    segment_duration: float,
    amplitudes: dict[str, tuple[float, ...]],
    wave: Literal["sine", "triangle"] = "sine",
    cycles: float = 1.0,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A sequence such as ``"CBA"``: each segment starts where the previous one ended.

    Returns:
        ``t (steps,)``, ``T_ref (steps, 6)``, ``dT_ref (steps, 6)``.
    """
    for name in names or " ":
        if name not in PRIMITIVES or name not in amplitudes:
            raise ConfigError(
                f"unknown primitive {name!r} in sequence {names!r} (or no amplitude for it); valid: "
                + ", ".join(f"{k} ({v})" for k, v in PRIMITIVES.items())
            )
    n = int(round(segment_duration / dt))
    t_seg = torch.arange(n, dtype=start.dtype) * dt
    Ts, dTs = [], []
    center = start.clone()
    for name in names:
        T, dT = pose_primitive(name, center, t_seg, segment_duration, amplitudes[name], wave, cycles)
        # End pose of this segment = start of the next.
        T_end, _ = pose_primitive(
            name,
            center,
            torch.tensor([segment_duration], dtype=start.dtype),
            segment_duration,
            amplitudes[name],
            wave,
            cycles,
        )
        Ts.append(T)
        dTs.append(dT)
        center = T_end[0]
    Ts.append(center[None])
    dTs.append(torch.zeros_like(center[None]))
    T_all, dT_all = torch.cat(Ts), torch.cat(dTs)
    return torch.arange(len(T_all), dtype=start.dtype) * dt, T_all, dT_all


def pose_reference_to_actuator(
    schema: BodySchema, T_ref: torch.Tensor, dT_ref: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Map a pose reference through a schema: ``q_ref = q_a(T_ref)``, ``dq_ref = J_inv dT_ref``."""
    q, J = schema.q_a_and_J_inv(T_ref)
    return q, (J @ dT_ref.unsqueeze(-1)).squeeze(-1)
