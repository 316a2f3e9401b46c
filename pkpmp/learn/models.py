"""Learned body schemas: the paper's ANN and PINN, and a structure-aware leg-wise network.

Every model is a ``torch.nn.Module`` that is also a :class:`~pkpmp.kinematics.schema.BodySchema`:
``q_a(T)`` by a forward pass and ``J_inv(T) = dq_a/dT`` by differentiation -- for training by
autograd (``torch.autograd.grad(..., is_grads_batched=True)``, twice differentiable), at inference
for PINN and leg-wise by the paper's chain rule ``(dq/dP_g)(dP_g/dT)`` from layer Jacobians and the
transform layer's own Jacobian (3x cheaper per PMP step; tests prove both equal). Both work inside
``torch.no_grad()`` callers such as the PMP engine.

- :class:`ANNSchema` -- pose (normalised to the workspace box) -> MLP -> ``q_a`` (linear
  output, the paper's Eq. 9-10).
- :class:`PINNSchema` -- pose -> :class:`~pkpmp.learn.transform.TransformLayer` -> global
  anchors ``P_g`` (normalised) -> MLP (3 x 256, SiLU) -> Softplus -> ``q_a`` scaled to the
  stroke (the paper's Fig. 1b / 2a).
- :class:`PaperANNSchema`, :class:`PaperPINNSchema` -- the same two as the paper describes them: raw inputs in
  the authors' units (mm, degrees), outputs and loss in mm; the ablation (``benchmarks/learned.py``) compares them
  with the normalised ones above.
- :class:`LegwiseSchema` -- structure-aware (the paper's future work): one small network
  shared by all legs, fed each leg's anchor vector ``P_g,i - B_i`` expressed in that leg's
  mount frame and a one-hot leg identity, so every leg learns from every sample and
  leg-specific deviations (calibration) stay learnable.
- :class:`GeometryPINNSchema` -- the PINN with **learnable geometry**: the transform layer places learned
  output-body points, the actuator coordinate is analytic in learned base pivots and actuator zeros, and a
  residual network (initialised at zero) learns only what geometry cannot explain; trained from measured pairs
  by :func:`pkpmp.learn.geometry.train_geometry_schema` (geometry first, then the residual).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Literal

import numpy as np
import pinocchio as pin
import torch
from torch import nn

from pkpmp.errors import ConfigError, PkpmpError
from pkpmp.kinematics.pinocchio_backend import PinocchioKinematics
from pkpmp.kinematics.sampling import sample_workspace
from pkpmp.kinematics.schema import PoseKernel
from pkpmp.learn.transform import TransformLayer, output_points
from pkpmp.robot.description import Robot
from pkpmp.validation import check_memory, integer

__all__ = [
    "mlp_params",
    "mlp_with_jacobian",
    "numpy_sigmoid",
    "LearnedSchema",
    "ANNSchema",
    "PINNSchema",
    "PaperANNSchema",
    "PaperPINNSchema",
    "LegwiseSchema",
    "GeometryPINNSchema",
    "MODELS",
    "build_model",
]


def mlp_params(net: nn.Sequential) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """``(W, b)`` of every Linear layer of a Linear/SiLU MLP (SiLU after every hidden layer).

    Raises:
        ConfigError: the network is not such an MLP (the message names the first layer that is not).
    """
    for i, layer in enumerate(net):
        want = nn.Linear if i % 2 == 0 else nn.SiLU
        if not isinstance(layer, want) or len(net) % 2 == 0:
            raise ConfigError(
                f"expected Linear/SiLU layers alternating and ending in Linear; layer {i} is {type(layer).__name__}"
            )
    return [(layer.weight, layer.bias) for layer in net if isinstance(layer, nn.Linear)]


def numpy_sigmoid(h: np.ndarray) -> np.ndarray:
    """The logistic function without overflow warnings: ``(1 + tanh(h / 2)) / 2``."""
    return 0.5 * (1.0 + np.tanh(0.5 * h))


def mlp_with_jacobian(params: Sequence[tuple[Any, Any]], x: Any, sigmoid: Callable[[Any], Any] = torch.sigmoid) -> Any:
    """Output ``(..., m)`` and input Jacobian ``(..., m, k)`` of a Linear/SiLU MLP, in one pass.

    The paper's Eq. 11, ``J = W_M prod diag(f'(h_i)) W_i``, accumulated from the output side (one
    ``(m x width)`` product per layer): far fewer operations than a batched backward pass for small
    batches, and exact. Written with operators only, so the same code runs on torch tensors
    (``params = mlp_params(net)``) and on numpy arrays (``sigmoid=numpy_sigmoid``, the one-pose kernels).

    Args:
        params: ``[(W, b), ...]`` per Linear layer, SiLU between them.
        x: ``(..., k)`` input.
        sigmoid: the logistic function of the array library.
    """
    slopes = []
    h = x
    for W, b in params[:-1]:
        h = h @ W.T + b
        sig = sigmoid(h)
        slopes.append(sig * (1 + h * (1 - sig)))  # d silu / dh at this layer's pre-activation
        h = h * sig
    W, b = params[-1]
    y = h @ W.T + b
    J = W
    for (W, _), slope in zip(reversed(params[:-1]), reversed(slopes)):
        J = (J * slope[..., None, :]) @ W
    if J.ndim < x.ndim + 1:  # no hidden layer
        J = (torch if isinstance(J, torch.Tensor) else np).broadcast_to(J, (*x.shape[:-1], *J.shape))
    return y, J


def mlp(n_in: int, n_out: int, hidden: tuple[int, ...], activation: type[nn.Module] = nn.SiLU) -> nn.Sequential:
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [nn.Linear(n_in, h), activation()]
        n_in = h
    layers.append(nn.Linear(n_in, n_out))
    return nn.Sequential(*layers)


class LearnedSchema(nn.Module):
    """Base of the learned schemas: stroke scaling, dtype handling, autodiff ``J_inv``."""

    kind: str = "learned"
    # buffers (register_buffer) and the network, declared for the type checker
    q_lo: torch.Tensor
    q_span: torch.Tensor
    q_base: torch.Tensor
    pose_lo: torch.Tensor
    pose_span: torch.Tensor
    net: nn.Sequential
    #: a loaded checkpoint's metadata (:func:`pkpmp.learn.load_schema`); ``None`` for a model built here
    metadata: dict[str, Any] | None = None

    def __init__(self, robot: Robot, hidden: tuple[int, ...]):
        super().__init__()
        self.robot = robot
        self.hidden = tuple(int(h) for h in hidden)
        lo, hi = robot.stroke_lower, robot.stroke_upper
        self.register_buffer("q_lo", torch.as_tensor(lo, dtype=torch.float32))
        self.register_buffer("q_span", torch.as_tensor(hi - lo, dtype=torch.float32))
        # Softplus output base: one stroke below the stroke, never below 0 for a length, so the
        # targets sit on the near-linear part of the Softplus ((q - base) / span in [1, 2]).
        base = lo - (hi - lo)
        base = np.where([a.kind == "prismatic" for a in robot.actuators], np.maximum(base, 0.0), base)
        self.register_buffer("q_base", torch.as_tensor(base, dtype=torch.float32))
        self.register_buffer("pose_lo", torch.as_tensor(robot.workspace_lower, dtype=torch.float32))
        self.register_buffer(
            "pose_span", torch.as_tensor(robot.workspace_upper - robot.workspace_lower, dtype=torch.float32)
        )

    @property
    def architecture(self) -> dict:
        return {"kind": self.kind, "hidden": list(self.hidden)}

    @classmethod
    def network_io(cls, robot: Robot) -> tuple[int, int]:  # pragma: no cover - abstract
        """Input and output widths of this kind's MLP ``net`` for ``robot`` (checkpoint shape checks)."""
        raise NotImplementedError

    def loss_residual(self, q: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """What the reconstruction loss squares: the error as a fraction of each actuator's stroke."""
        return (q - y) / self.q_span

    def _pose_normalised(self, pose: torch.Tensor) -> torch.Tensor:
        return 2 * (pose - self.pose_lo) / self.pose_span - 1

    def forward(self, pose: torch.Tensor) -> torch.Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    # --- BodySchema -------------------------------------------------------------------------
    def _model_dtype(self) -> torch.dtype:
        return self.q_lo.dtype

    def q_a(self, pose: torch.Tensor) -> torch.Tensor:
        """``(..., n_act)`` in the dtype of ``pose``."""
        return self.forward(pose.to(self._model_dtype())).to(pose.dtype)

    def q_a_and_J_inv(self, pose: torch.Tensor, create_graph: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        """``q_a`` and ``J_inv = dq_a/dT (..., n_act, n_pose)`` by one batched backward pass."""
        n = self.robot.n_act
        with torch.enable_grad():
            x = pose.to(self._model_dtype())
            if not x.requires_grad:
                x = x.detach().requires_grad_(True)
            q = self.forward(x)
            eye = torch.eye(n, dtype=q.dtype, device=q.device)
            go = eye.reshape(n, *([1] * (q.dim() - 1)), n).expand(n, *q.shape)
            (J,) = torch.autograd.grad(q, x, grad_outputs=go, is_grads_batched=True, create_graph=create_graph)
        J = torch.movedim(J, 0, -2)  # (n_act, ..., n_pose) -> (..., n_act, n_pose)
        if not create_graph:
            q, J = q.detach(), J.detach()
        return q.to(pose.dtype), J.to(pose.dtype)

    def J_inv(self, pose: torch.Tensor) -> torch.Tensor:
        return self.q_a_and_J_inv(pose)[1]

    def pose_kernel(self) -> PoseKernel:  # pragma: no cover - abstract
        """``T (n_pose,) -> (q_a (n_act,), J_inv (n_act, n_pose))`` in numpy for one pose: the same
        network (weights shared, not copied, on the CPU) and the same chain rule as
        :meth:`q_a_and_J_inv`, for the one-robot PMP loop; the network runs in the model's dtype,
        everything around it in float64."""
        raise NotImplementedError

    def _numpy(self, *names: str) -> list[np.ndarray]:
        """Buffers as float64 numpy arrays."""
        return [getattr(self, n).detach().cpu().double().numpy() for n in names]

    def _numpy_params(self) -> tuple[list[tuple[np.ndarray, np.ndarray]], np.dtype]:
        params = [(W.detach().cpu().numpy(), b.detach().cpu().numpy()) for W, b in mlp_params(self.net)]
        return params, params[0][0].dtype


class _AnchorSchema(LearnedSchema):
    """A schema whose network sees only the transform layer's anchors: the paper's Eq. 14 chain rule.

    ``J_inv = (dq/dP_g) (dP_g/dT)``: the first factor from the network's layer Jacobians (the paper's
    Eq. 11, :func:`mlp_with_jacobian`), the second from the transform layer's own chain -- no autograd
    graph at inference. Training (``create_graph=True``) keeps the plain autograd path, which is twice
    differentiable; tests prove both paths agree.
    """

    transform: TransformLayer
    softplus: nn.Softplus

    def __init__(self, robot: Robot, hidden: tuple[int, ...], evaluator: Literal["direct", "pk"]):
        super().__init__(robot, hidden)
        self.transform = TransformLayer(robot, evaluator)
        self.softplus = nn.Softplus()

    def from_anchors(self, P: torch.Tensor) -> torch.Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def from_anchors_with_jacobian(self, P: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:  # pragma: no cover
        raise NotImplementedError

    def forward(self, pose: torch.Tensor) -> torch.Tensor:
        return self.from_anchors(self.transform(pose))

    def q_a_and_J_inv(self, pose: torch.Tensor, create_graph: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
        if create_graph or not self.transform.prismatic_first:
            return super().q_a_and_J_inv(pose, create_graph)
        x = pose.detach().to(self._model_dtype())
        with torch.no_grad():
            P, dP = self.transform.forward_with_jacobian(x)  # (..., n, 3), (..., n, 3, n_pose)
            q, dq_dP = self.from_anchors_with_jacobian(P)  # (..., n_act), (..., n_act, n, 3)
            J = torch.einsum("...anc,...ncp->...ap", dq_dP, dP)
        return q.detach().to(pose.dtype), J.to(pose.dtype)


class ANNSchema(LearnedSchema):
    """The paper's ANN baseline: normalised pose -> MLP -> actuator coordinates."""

    kind = "ann"

    def __init__(self, robot: Robot, hidden: tuple[int, ...] = (256, 256, 256)):
        super().__init__(robot, hidden)
        self.net = mlp(*self.network_io(robot), self.hidden)

    @classmethod
    def network_io(cls, robot: Robot) -> tuple[int, int]:
        return robot.n_pose, robot.n_act

    def forward(self, pose: torch.Tensor) -> torch.Tensor:
        return self.q_lo + self.q_span * (0.5 + 0.5 * self.net(self._pose_normalised(pose)))

    def pose_kernel(self) -> PoseKernel:
        params, dtype = self._numpy_params()
        q_lo, q_span, lo, span = self._numpy("q_lo", "q_span", "pose_lo", "pose_span")
        scale = (0.5 * q_span)[:, None] * (2 / span)  # dq/dz dz/dx dx/dT, around the network's dz/dx

        def kernel(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            z, dz = mlp_with_jacobian(params, (2 * (T - lo) / span - 1).astype(dtype), numpy_sigmoid)
            return q_lo + q_span * (0.5 + 0.5 * z), scale * dz

        return kernel


class PINNSchema(_AnchorSchema):
    """The paper's PINN: pose -> rigid-body transform layer -> normalised ``P_g`` -> MLP -> Softplus."""

    kind = "pinn"
    p_mean: torch.Tensor
    p_std: torch.Tensor

    def __init__(
        self, robot: Robot, hidden: tuple[int, ...] = (256, 256, 256), evaluator: Literal["direct", "pk"] = "direct"
    ):
        super().__init__(robot, hidden, evaluator)
        # Normalisation of P_g from the workspace (deterministic: box corners + fixed samples).
        with torch.no_grad():
            T = torch.as_tensor(_workspace_grid(robot), dtype=torch.float64)
            P = self.transform(T).reshape(len(T), -1)
        self.register_buffer("p_mean", P.mean(0).float())
        self.register_buffer("p_std", P.std(0).clamp_min(1e-6).float())
        self.net = mlp(*self.network_io(robot), self.hidden)

    @classmethod
    def network_io(cls, robot: Robot) -> tuple[int, int]:
        return 3 * len(output_points(robot)[0]), robot.n_act

    def from_anchors(self, P: torch.Tensor) -> torch.Tensor:
        """``q_a`` from the global anchors ``P_g (..., n, 3)``: the learned part of the PINN."""
        z = self.net((P.flatten(-2) - self.p_mean) / self.p_std)
        return self.q_base + self.q_span * self.softplus(z)

    def from_anchors_with_jacobian(self, P: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``q_a`` and ``dq_a/dP_g (..., n_act, n, 3)``."""
        z, dz = mlp_with_jacobian(mlp_params(self.net), (P.flatten(-2) - self.p_mean) / self.p_std)
        q = self.q_base + self.q_span * self.softplus(z)
        dq = (self.q_span * torch.sigmoid(z)).unsqueeze(-1) * dz / self.p_std
        return q, dq.reshape(*dq.shape[:-1], P.shape[-2], 3)

    def pose_kernel(self) -> PoseKernel:
        anchors = self.transform.pose_kernel()
        params, dtype = self._numpy_params()
        q_base, q_span, mean, std = self._numpy("q_base", "q_span", "p_mean", "p_std")

        def kernel(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            P, dP = anchors(T)
            z, dz = mlp_with_jacobian(params, ((P.reshape(-1) - mean) / std).astype(dtype), numpy_sigmoid)
            dq_dP = (q_span * numpy_sigmoid(z))[:, None] * dz / std  # d softplus = sigmoid
            return q_base + q_span * np.logaddexp(0.0, z), dq_dP @ dP.reshape(-1, dP.shape[-1])

        return kernel


def _output_layer(net: nn.Sequential) -> nn.Linear:
    layer = net[-1]
    assert isinstance(layer, nn.Linear)
    return layer


def _paper_units(robot: Robot) -> tuple[torch.Tensor, torch.Tensor]:
    """Per pose coordinate and per actuator: how many of the paper's units (mm, degrees) one SI unit is."""
    deg = 180.0 / np.pi
    pose = np.where(robot.angular_coordinates, deg, 1e3)
    act = np.array([1e3 if a.kind == "prismatic" else deg for a in robot.actuators])
    return torch.as_tensor(pose, dtype=torch.float32), torch.as_tensor(act, dtype=torch.float32)


class PaperANNSchema(ANNSchema):
    """The paper's ANN as the paper describes it: the pose in the authors' units (mm, degrees) fed to the MLP as it
    is -- no normalisation -- and a linear output in mm (or degrees), trained on the reconstruction loss in those
    units (:meth:`loss_residual`). The paper gives no width: 3 x 256 SiLU, as its PINN. One choice of ours: the
    output bias starts at the mid-stroke value (from the description): Adam moves a bias by about its learning rate
    per step, so from 0 to a length of 1000 mm at 1e-3 is of the order of a million steps."""

    kind = "ann_paper"
    pose_unit: torch.Tensor
    q_unit: torch.Tensor

    def __init__(self, robot: Robot, hidden: tuple[int, ...] = (256, 256, 256)):
        super().__init__(robot, hidden)
        pose_unit, q_unit = _paper_units(robot)
        self.register_buffer("pose_unit", pose_unit)
        self.register_buffer("q_unit", q_unit)
        with torch.no_grad():
            _output_layer(self.net).bias.copy_((self.q_lo + 0.5 * self.q_span) * q_unit)

    def forward(self, pose: torch.Tensor) -> torch.Tensor:
        return self.net(pose * self.pose_unit) / self.q_unit

    def loss_residual(self, q: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """The reconstruction error in the paper's units (mm, degrees)."""
        return (q - y) * self.q_unit

    def pose_kernel(self) -> PoseKernel:
        params, dtype = self._numpy_params()
        pose_unit, q_unit = self._numpy("pose_unit", "q_unit")

        def kernel(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            z, dz = mlp_with_jacobian(params, (T * pose_unit).astype(dtype), numpy_sigmoid)
            return z / q_unit, dz * pose_unit[None, :] / q_unit[:, None]

        return kernel


class PaperPINNSchema(PINNSchema):
    """The paper's PINN as the paper describes it: the transform layer's ``P_g`` in mm fed to the 3 x 256 SiLU MLP
    as it is (no normalisation), a SoftPlus output in mm (degrees for a rotary actuator, above one stroke below
    its range), the reconstruction loss in those units (:meth:`loss_residual`) plus the ``J_inv`` term of the
    recipe. As :class:`PaperANNSchema`, the output bias starts at the mid-stroke value."""

    kind = "pinn_paper"
    q_unit: torch.Tensor
    q_floor: torch.Tensor

    def __init__(
        self, robot: Robot, hidden: tuple[int, ...] = (256, 256, 256), evaluator: Literal["direct", "pk"] = "direct"
    ):
        super().__init__(robot, hidden, evaluator)
        _, q_unit = _paper_units(robot)
        self.register_buffer("q_unit", q_unit)
        prismatic = torch.as_tensor([a.kind == "prismatic" for a in robot.actuators])
        self.register_buffer("q_floor", torch.where(prismatic, torch.zeros_like(self.q_base), self.q_base))
        with torch.no_grad():
            mid = (self.q_lo + 0.5 * self.q_span - self.q_floor) * q_unit
            _output_layer(self.net).bias.copy_(mid + torch.log(-torch.expm1(-mid)))  # softplus^-1(mid)

    def from_anchors(self, P: torch.Tensor) -> torch.Tensor:
        return self.q_floor + self.softplus(self.net(P.flatten(-2) * 1e3)) / self.q_unit

    def from_anchors_with_jacobian(self, P: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        z, dz = mlp_with_jacobian(mlp_params(self.net), P.flatten(-2) * 1e3)
        q = self.q_floor + self.softplus(z) / self.q_unit
        dq = (torch.sigmoid(z) / self.q_unit).unsqueeze(-1) * dz * 1e3
        return q, dq.reshape(*dq.shape[:-1], P.shape[-2], 3)

    def loss_residual(self, q: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """The reconstruction error in the paper's units (mm, degrees)."""
        return (q - y) * self.q_unit

    def pose_kernel(self) -> PoseKernel:
        anchors = self.transform.pose_kernel()
        params, dtype = self._numpy_params()
        q_unit, q_floor = self._numpy("q_unit", "q_floor")

        def kernel(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            P, dP = anchors(T)
            z, dz = mlp_with_jacobian(params, (P.reshape(-1) * 1e3).astype(dtype), numpy_sigmoid)
            dq_dP = (numpy_sigmoid(z) / q_unit)[:, None] * dz * 1e3
            return q_floor + np.logaddexp(0.0, z) / q_unit, dq_dP @ dP.reshape(-1, dP.shape[-1])

        return kernel


class LegwiseSchema(_AnchorSchema):
    """Structure-aware: one network shared by all legs on each leg's local anchor vector."""

    kind = "legwise"
    mount_R: torch.Tensor
    mount_p: torch.Tensor
    v_mean: torch.Tensor
    v_std: torch.Tensor
    leg_id: torch.Tensor

    def __init__(
        self, robot: Robot, hidden: tuple[int, ...] = (128, 128, 128), evaluator: Literal["direct", "pk"] = "direct"
    ):
        if not robot.legs:
            raise PkpmpError(
                f"the leg-wise schema needs legs (one serial chain per actuator from the base to a platform anchor); "
                f"{robot.name} has none: use 'pinn' or 'ann'"
            )
        super().__init__(robot, hidden, evaluator)
        pk = PinocchioKinematics(robot)
        pin.forwardKinematics(robot.model, pk.data, robot.neutral_configuration())
        R = np.stack([pk.data.oMi[leg.joint_ids[0]].rotation for leg in robot.legs])
        p = np.stack([pk.data.oMi[leg.joint_ids[0]].translation for leg in robot.legs])
        self.register_buffer("mount_R", torch.as_tensor(R, dtype=torch.float32))
        self.register_buffer("mount_p", torch.as_tensor(p, dtype=torch.float32))
        with torch.no_grad():
            v = self._leg_vectors(torch.as_tensor(_workspace_grid(robot), dtype=torch.float64))
            v = v.reshape(-1, 3)
        self.register_buffer("v_mean", v.mean(0).float())
        self.register_buffer("v_std", v.std(0).clamp_min(1e-6).float())
        # Shared weights plus a one-hot leg identity, so the network can still learn what
        # differs between legs on a real machine (calibration offsets, anchor errors).
        self.register_buffer("leg_id", torch.eye(len(robot.legs), dtype=torch.float32))
        self.net = mlp(*self.network_io(robot), self.hidden)

    @classmethod
    def network_io(cls, robot: Robot) -> tuple[int, int]:
        return 3 + max(1, len(robot.legs)), 1

    def _leg_vectors(self, pose: torch.Tensor) -> torch.Tensor:
        return self._local(self.transform(pose))

    def _local(self, P: torch.Tensor) -> torch.Tensor:
        d = P - self.mount_p.to(P.dtype)
        return torch.einsum("nji,...nj->...ni", self.mount_R.to(P.dtype), d)  # R_i^T (P_i - p_i)

    def from_anchors(self, P: torch.Tensor) -> torch.Tensor:
        """``q_a`` from the global anchors ``P_g (..., n, 3)``."""
        v = (self._local(P) - self.v_mean) / self.v_std
        ids = self.leg_id.to(v.dtype).expand(*v.shape[:-1], self.leg_id.shape[0])
        z = self.net(torch.cat([v, ids], -1)).squeeze(-1)
        return self.q_base + self.q_span * self.softplus(z)

    def from_anchors_with_jacobian(self, P: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``q_a`` and ``dq_a/dP_g (..., n_act, n, 3)`` (leg ``i`` depends on anchor ``i`` only)."""
        v = (self._local(P) - self.v_mean) / self.v_std
        ids = self.leg_id.to(v.dtype).expand(*v.shape[:-1], self.leg_id.shape[0])
        z, dz = mlp_with_jacobian(mlp_params(self.net), torch.cat([v, ids], -1))  # (..., n, 1), (..., n, 1, 3 + n)
        z = z.squeeze(-1)
        dq_dv = (self.q_span * torch.sigmoid(z)).unsqueeze(-1) * dz[..., 0, :3] / self.v_std  # (..., n, 3)
        dq_dP = torch.einsum("...ni,nji->...nj", dq_dv, self.mount_R.to(P.dtype))  # v = R^T (P - p)
        n = P.shape[-2]
        eye = torch.eye(n, dtype=P.dtype, device=P.device)
        return self.q_base + self.q_span * self.softplus(z), eye.unsqueeze(-1) * dq_dP.unsqueeze(-3)

    def pose_kernel(self) -> PoseKernel:
        anchors = self.transform.pose_kernel()
        params, dtype = self._numpy_params()
        q_base, q_span, mount_R, mount_p, v_mean, v_std, leg_id = self._numpy(
            "q_base", "q_span", "mount_R", "mount_p", "v_mean", "v_std", "leg_id"
        )

        def kernel(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            P, dP = anchors(T)
            v = (np.einsum("nji,nj->ni", mount_R, P - mount_p) - v_mean) / v_std  # R_i^T (P_i - p_i)
            z, dz = mlp_with_jacobian(params, np.concatenate([v, leg_id], -1).astype(dtype), numpy_sigmoid)
            z = z[:, 0]
            dq_dv = (q_span * numpy_sigmoid(z))[:, None] * dz[:, 0, :3] / v_std
            dq_dP = np.einsum("ni,nji->nj", dq_dv, mount_R)
            return q_base + q_span * np.logaddexp(0.0, z), np.einsum("nc,ncp->np", dq_dP, dP)

        return kernel


class GeometryPINNSchema(LearnedSchema):
    """The PINN with learnable geometry (length legs: Stewart / SPS platforms)::

        q_a,i = (l0_i + dl_i) + s_i L_i + r_i net(L_i, f_i, e_i),   L_i = |P_i(T) - (B_i + dB_i)|,
        P_i(T) = t(T) + R(T) (A_i + dA_i)

    ``A_i`` (output frame), ``B_i`` (reference frame), ``l0_i``, ``s_i``: each leg's anchor, pivot, length base and
    sign as the closed form reads them from the description (:mod:`pkpmp.kinematics.legs`); ``dA``, ``dB``, ``dl``
    the learned geometry (parameters ``d_anchor``, ``d_pivot``, ``d_zero``, zero at start); ``P_i(T)`` placed by the
    PINN's transform layer (:meth:`~pkpmp.learn.transform.TransformLayer.forward_with_jacobian` with the learned
    anchors). The residual is one network
    shared by the legs (as the leg-wise schema's), fed what an actuator's own errors depend on: its leg's length
    ``L_i`` (a screw's lead error is periodic in it), the static force ``f_i`` the leg carries when the output
    holds a unit weight (``J^T f = (0, 0, -1, 0, 0, 0)`` with ``J`` the model's own geometric ``J_inv``: a
    compliance is proportional to it), and the leg's one-hot identity ``e_i``; ``r_i = 1e-3`` x the stroke scales
    it, and its last layer starts at zero, so a fresh model *is* the geometric schema. ``J_inv`` by autograd
    (the force feature is itself a Jacobian). float64 throughout (micrometres on a half-metre machine).

    Raises:
        PkpmpError: a robot whose legs are not all length legs (the message says what is supported).
    """

    kind = "pinn_geometry"
    anchor0: torch.Tensor
    pivot0: torch.Tensor
    base0: torch.Tensor
    sign: torch.Tensor
    r_span: torch.Tensor
    l_mean: torch.Tensor
    l_std: torch.Tensor
    f_mean: torch.Tensor
    f_std: torch.Tensor
    leg_id: torch.Tensor
    unit_weight: torch.Tensor

    @staticmethod
    def unsupported(robot: Robot) -> str | None:
        """Why ``robot`` cannot have learnable geometry (``None``: it can, as far as its legs tell)."""
        from pkpmp.errors import KinematicsError
        from pkpmp.kinematics.closed_form import ClosedFormKinematics

        try:
            geometry = ClosedFormKinematics(robot).geometry
        except KinematicsError as e:
            return f"learnable geometry needs the closed form's leg geometry; {robot.name}: {e}"
        if any(g.kind != "length" for g in geometry):
            return (f"learnable geometry is implemented for length legs (Stewart / SPS platforms: q_a from |P - B|); "
                    f"{robot.name}'s legs are {sorted({g.kind for g in geometry})}: train 'pinn' without it, or "
                    "calibrate the geometry (pkpmp calibrate)")  # fmt: skip
        return None

    def __init__(self, robot: Robot, hidden: tuple[int, ...] = (32, 32)):
        from pkpmp.kinematics.closed_form import ClosedFormKinematics

        reason = self.unsupported(robot)
        if reason is not None:
            raise PkpmpError(reason)
        geometry = ClosedFormKinematics(robot).geometry
        super().__init__(robot, hidden)
        self.transform = TransformLayer(robot, "direct")
        if not self.transform.prismatic_first:  # forward_with_jacobian's chain rule assumes it
            raise PkpmpError(f"learnable geometry needs the pose chain's translations first; {robot.name}'s are not")
        f64 = torch.float64
        n = len(geometry)
        self.register_buffer("anchor0", torch.as_tensor(np.array([g.anchor for g in geometry]), dtype=f64))
        self.register_buffer("pivot0", torch.as_tensor(np.array([g.pivot for g in geometry]), dtype=f64))
        self.register_buffer("base0", torch.as_tensor([g.length_base for g in geometry], dtype=f64))
        self.register_buffer("sign", torch.as_tensor([g.length_sign for g in geometry], dtype=f64))
        self.register_buffer("r_span", 1e-3 * self.q_span.double())
        self.register_buffer("leg_id", torch.eye(n, dtype=f64))
        weight = torch.zeros(robot.n_pose, dtype=f64)
        weight[list(robot.pose_names).index("z")] = -1.0
        self.register_buffer("unit_weight", weight)
        self.d_anchor = nn.Parameter(torch.zeros(n, 3, dtype=f64))
        self.d_pivot = nn.Parameter(torch.zeros(n, 3, dtype=f64))
        self.d_zero = nn.Parameter(torch.zeros(n, dtype=f64))
        with torch.no_grad():
            length, force = self._legs(torch.as_tensor(_workspace_grid(robot), dtype=f64))
        self.register_buffer("l_mean", length.mean(0))
        self.register_buffer("l_std", length.std(0).clamp_min(1e-6))
        self.register_buffer("f_mean", force.mean(0))
        self.register_buffer("f_std", force.std(0).clamp_min(1e-9))
        self.net = mlp(*self.network_io(robot), self.hidden)
        last = self.net[-1]
        assert isinstance(last, nn.Linear)
        with torch.no_grad():
            last.weight.zero_()
            last.bias.zero_()
        self.double()

    @classmethod
    def network_io(cls, robot: Robot) -> tuple[int, int]:
        return 2 + robot.n_act, 1

    @property
    def geometry_parameters(self) -> list[nn.Parameter]:
        """The learned geometry: ``d_anchor`` (n, 3) [m, output frame], ``d_pivot`` (n, 3) [m, reference frame],
        ``d_zero`` (n,) [m]."""
        return [self.d_anchor, self.d_pivot, self.d_zero]

    def network_parameters(self) -> list[nn.Parameter]:
        return list(self.net.parameters())

    def _legs(self, pose: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Each leg's length ``L (..., n)`` [m] and the static force ``f (..., n)`` [N] it carries under a unit weight
        at the output (the learned geometry's own ``J^T f = w``)."""
        P, dP = self.transform.forward_with_jacobian(pose, anchors=self.anchor0 + self.d_anchor)
        d = P - (self.pivot0 + self.d_pivot)
        length = torch.linalg.vector_norm(d, dim=-1)
        u = self.sign.unsqueeze(-1) * d / length.unsqueeze(-1)
        J = torch.einsum("...nc,...ncp->...np", u, dP)  # the geometric J_inv
        w = self.unit_weight.expand(*pose.shape[:-1], -1).unsqueeze(-1)
        return length, torch.linalg.solve(J.transpose(-1, -2), w).squeeze(-1)

    def forward(self, pose: torch.Tensor) -> torch.Tensor:
        length, force = self._legs(pose)
        n = length.shape[-1]
        x = torch.cat(
            [((length - self.l_mean) / self.l_std).unsqueeze(-1), ((force - self.f_mean) / self.f_std).unsqueeze(-1),
             self.leg_id.expand(*length.shape[:-1], n, n)], -1,
        )  # fmt: skip
        return self.base0 + self.d_zero + self.sign * length + self.r_span * self.net(x).squeeze(-1)

    def pose_kernel(self) -> PoseKernel:
        def kernel(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            q, J = self.q_a_and_J_inv(torch.as_tensor(T, dtype=torch.float64)[None])
            return q[0].cpu().numpy(), J[0].cpu().numpy()

        return kernel


def _workspace_grid(robot: Robot, n: int = 4096) -> np.ndarray:
    """The fixed poses the normalisation statistics are computed on (seed 12345, not the training seed)."""
    return sample_workspace(robot, n, seed=12345)


MODELS: dict[str, type[LearnedSchema]] = {
    "ann": ANNSchema,
    "pinn": PINNSchema,
    "ann_paper": PaperANNSchema,
    "pinn_paper": PaperPINNSchema,
    "legwise": LegwiseSchema,
    "pinn_geometry": GeometryPINNSchema,
}


def build_model(robot: Robot, kind: str, hidden: tuple[int, ...] | None = None, seed: int = 0) -> LearnedSchema:
    """A fresh model of ``kind`` (a key of :data:`MODELS`: ``ann``, ``pinn``, ``ann_paper``, ``pinn_paper``,
    ``legwise``, ``pinn_geometry``) for ``robot``.

    The initial weights come from ``torch.manual_seed(seed)`` inside a forked RNG state, so
    the same seed gives the same model and the caller's RNG is untouched.

    Raises:
        PkpmpError: unknown kind (the message lists the valid ones).
    """
    if kind not in MODELS:
        raise ConfigError(f"unknown model {kind!r}; valid: {', '.join(MODELS)}")
    cls = MODELS[kind]
    if hidden is not None:
        hidden = tuple(integer("hidden layer width", h, lo=1) for h in hidden)
        if not hidden:
            raise ConfigError("a learned schema needs at least one hidden layer")
    widths = [cls.network_io(robot)[0], *(hidden or (256,) * 3), cls.network_io(robot)[1]]
    n_params = sum(b * (a + 1) for a, b in zip(widths, widths[1:]))
    # weights, gradients and Adam's two moments, float32
    check_memory(16 * n_params, f"a {kind} network with hidden layers {list(hidden or ())}", "use narrower layers")
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return cls(robot) if hidden is None else cls(robot, hidden=tuple(hidden))  # type: ignore[call-arg]
