"""Learned schemas: transform layer vs Pinocchio, autodiff Jacobians, training, measured data, checkpoints."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import ROBOTS, pinocchio_anchors, reference_for
from tolerances import PK_FLOAT32_OFFSETS

from pkpmp import PkpmpError, load_robot
from pkpmp.kinematics import ClosedFormKinematics, sample_workspace
from pkpmp.kinematics.crosscheck import central_difference_jacobian
from pkpmp.learn import (
    RECIPES,
    TransformLayer,
    build_model,
    evaluate_schema,
    load_measured,
    load_schema,
    read_metadata,
    save_measured,
    save_schema,
    self_supervised_dataset,
    train_schema,
)
from pkpmp.robot import designs, parse_robot

TINY = RECIPES["quick"].with_overrides(n_samples=4000, epochs=3, batch_size=256)


@pytest.mark.parametrize("name", ROBOTS)
@pytest.mark.parametrize("evaluator", ["pk", "direct"])
def test_transform_layer_matches_pinocchio_anchors(name, evaluator):
    ref = reference_for(name)
    layer = TransformLayer(ref.robot, evaluator)
    P = layer(torch.as_tensor(ref.poses[:200])).numpy()
    np.testing.assert_allclose(P, pinocchio_anchors(ref.robot, ref.poses[:200]), atol=PK_FLOAT32_OFFSETS, rtol=0)


def test_direct_evaluator_equals_pytorch_kinematics_and_is_twice_differentiable():
    robot = load_robot("stewart_sim")
    T = torch.as_tensor(sample_workspace(robot, 64, seed=2))
    direct, pk = TransformLayer(robot, "direct"), TransformLayer(robot, "pk")
    torch.testing.assert_close(direct(T), pk(T), atol=1e-12, rtol=0)
    x = T[:2].clone().requires_grad_(True)
    assert torch.autograd.gradgradcheck(lambda p: direct(p), (x,))


@pytest.mark.parametrize("kind", ["ann", "pinn", "legwise", "ann_paper", "pinn_paper"])
@pytest.mark.parametrize("name", ["sps6_prototype", "delta_rotary"])
def test_autodiff_jacobian_equals_differences(kind, name):
    robot = load_robot(name)
    model = build_model(robot, kind).double()
    T = torch.as_tensor(sample_workspace(robot, 16, seed=3))
    q, J = model.q_a_and_J_inv(T)
    assert q.shape == (16, robot.n_act) and J.shape == (16, robot.n_act, robot.n_pose)
    J_fd = central_difference_jacobian(lambda x: model.q_a(torch.as_tensor(x)).detach().numpy(), T.numpy())
    np.testing.assert_allclose(J.numpy(), J_fd, atol=1e-7)
    with torch.no_grad():  # the PMP engine calls it under no_grad
        torch.testing.assert_close(model.J_inv(T), J)


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_training_is_seeded_and_reproducible():
    robot = load_robot("delta_kr3_legs")
    a = train_schema(robot, build_model(robot, "pinn"), TINY, seed=7, progress=False)
    b = train_schema(robot, build_model(robot, "pinn"), TINY, seed=7, progress=False)
    np.testing.assert_array_equal(a.history[:, 1:3], b.history[:, 1:3])
    assert a.history[-1, 2] < a.history[0, 2]  # validation RMSE falls


def _perturbed(name: str, rng: np.random.Generator):
    """The 'real' robot: anchors moved by ~2 mm and leg offsets of ~1 mm (a geometry that differs)."""
    d = designs.BUNDLED[name]()
    da = rng.normal(0, 0.5, len(d.base_angles_deg))
    real = designs.LinearLegDesign(
        **{
            **d.__dict__,
            "base_radius": d.base_radius + 0.002,
            "platform_radius": d.platform_radius - 0.0015,
            "base_angles_deg": tuple(a + x for a, x in zip(d.base_angles_deg, da)),
        }
    )
    return parse_robot(real.urdf())


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["pinn", "legwise"])
def test_training_from_measured_data_beats_nominal_model(tmp_path, kind):
    rng = np.random.default_rng(0)
    nominal = load_robot("stewart_sim")
    real = _perturbed("stewart_sim", rng)
    leg_offsets = rng.normal(0, 0.002, 6)  # encoder zero errors [m]
    n = 22000
    poses = sample_workspace(nominal, n, seed=5)
    q_real = ClosedFormKinematics(real).q_a(torch.as_tensor(poses)).numpy() + leg_offsets + rng.normal(0, 1e-6, (n, 6))
    path = save_measured(nominal, tmp_path / "measured.csv", poses[:20000], q_real[:20000])
    data = load_measured(nominal, path)
    assert data.J_inv is None and len(data) == 20000
    recipe = RECIPES["quick"].with_overrides(epochs=40, batch_size=256)
    res = train_schema(nominal, build_model(nominal, kind), recipe, data=data, seed=0, progress=False)
    test_T, test_q = torch.as_tensor(poses[20000:]), torch.as_tensor(q_real[20000:])
    err_learned = (res.model.q_a(test_T) - test_q).pow(2).mean().sqrt().item()
    err_nominal = (ClosedFormKinematics(nominal).q_a(test_T) - test_q).pow(2).mean().sqrt().item()
    print(
        f"\n{kind}: held-out RMSE on the perturbed robot: learned {err_learned * 1e3:.3f} mm vs nominal "
        f"analytic {err_nominal * 1e3:.3f} mm ({err_nominal / err_learned:.1f}x better)"
    )
    assert err_learned < 0.5 * err_nominal


def test_measured_file_errors(tmp_path):
    robot = load_robot("stewart_sim")
    bad = tmp_path / "bad.csv"
    bad.write_text("x,y,z,roll,pitch,q1\n0,0,0.45,0,0,0.4\n")
    with pytest.raises(PkpmpError, match=r"missing columns \['yaw', 'q2'"):
        load_measured(robot, bad)
    with pytest.raises(PkpmpError, match="unknown data format '.txt'"):
        (tmp_path / "d.txt").write_text("1")
        load_measured(robot, tmp_path / "d.txt")
    np.savez(tmp_path / "nan.npz", pose=np.full((12, 6), np.nan), q_a=np.zeros((12, 6)))
    with pytest.raises(PkpmpError, match="non-finite"):
        load_measured(robot, tmp_path / "nan.npz")


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_checkpoint_round_trip_and_refusals(tmp_path):
    robot = load_robot("delta_kr3_legs")
    res = train_schema(robot, build_model(robot, "legwise"), TINY, seed=1, progress=False)
    path = save_schema(res, tmp_path / "s.pt")
    model = load_schema(path, robot)
    T = torch.as_tensor(sample_workspace(robot, 50, seed=4))
    torch.testing.assert_close(model.q_a(T), res.model.q_a(T), rtol=0, atol=0)
    meta = read_metadata(path)
    assert meta["robot"] == "delta_kr3_legs" and meta["geometry_hash"] == robot.geometry_hash
    assert meta["architecture"]["kind"] == "legwise" and meta["recipe"]["name"] == "quick"
    assert meta["validation"]["q_rmse"] == pytest.approx(res.val_rmse) and "library_version" in meta
    with pytest.raises(PkpmpError, match=r"trained for robot 'delta_kr3_legs' .* this robot is 'stewart_sim'"):
        load_schema(path, load_robot("stewart_sim"))
    blob = path.read_bytes()
    (tmp_path / "trunc.pt").write_bytes(blob[: len(blob) // 2])
    with pytest.raises(PkpmpError, match="not a readable pkpmp checkpoint"):
        load_schema(tmp_path / "trunc.pt", robot)
    (tmp_path / "text.pt").write_text("hello")
    with pytest.raises(PkpmpError, match="not a readable pkpmp checkpoint"):
        load_schema(tmp_path / "text.pt", robot)
    torch.save({"weights": torch.zeros(3)}, tmp_path / "other.pt")
    with pytest.raises(PkpmpError, match="not a pkpmp schema checkpoint"):
        load_schema(tmp_path / "other.pt", robot)
    torch.save({"format": "pkpmp-schema", "payload": _Evil()}, tmp_path / "evil.pt")
    with pytest.raises(PkpmpError, match="not a readable pkpmp checkpoint"):
        load_schema(tmp_path / "evil.pt", robot)


class _Evil:
    """Unpickling this would run code; weights_only loading must refuse it."""

    def __reduce__(self):
        return (print, ("pwned",))


def test_evaluate_in_and_outside_workspace():
    robot = load_robot("delta_kr3_legs")
    res = train_schema(robot, build_model(robot, "pinn"), TINY, seed=1, progress=False)
    inside = evaluate_schema(robot, res.model, n=2000)
    outside = evaluate_schema(robot, res.model, n=2000, band=0.3)
    assert inside.n == 2000 and 0 < outside.n <= 2000
    assert inside.rmse == pytest.approx(res.val_rmse, rel=0.5)
    assert 0 < inside.J_rel_error < 1


def test_self_supervised_labels_are_the_closed_form():
    robot = load_robot("delta_rotary")
    d = self_supervised_dataset(robot, 100, seed=0)
    q, J = ClosedFormKinematics(robot).q_a_and_J_inv(d.pose)
    torch.testing.assert_close(d.q_a, q)
    torch.testing.assert_close(d.J_inv, J)


@pytest.mark.parametrize("kind", ["pinn", "legwise", "pinn_paper"])
@pytest.mark.parametrize("name", ["sps6_prototype", "delta_rotary"])
def test_chain_rule_jacobian_equals_plain_autograd(kind, name):
    """Inference J_inv = (dq/dP_g)(dP_g/dT) from layer Jacobians equals the autograd path used in training."""
    from pkpmp.learn.models import LearnedSchema

    robot = load_robot(name)
    model = build_model(robot, kind).double()
    T = torch.as_tensor(sample_workspace(robot, 32, seed=8))
    q_fast, J_fast = model.q_a_and_J_inv(T)
    q_auto, J_auto = LearnedSchema.q_a_and_J_inv(model, T)
    torch.testing.assert_close(q_fast, q_auto, atol=1e-12, rtol=0)
    torch.testing.assert_close(J_fast, J_auto, atol=1e-10, rtol=1e-10)
    P, dP = model.transform.forward_with_jacobian(T)
    torch.testing.assert_close(dP, torch.func.vmap(torch.func.jacrev(model.transform))(T), atol=1e-12, rtol=0)


def test_self_supervised_poses_stay_inside_the_limits_unless_the_recipe_is_the_papers():
    """sps6_prototype's box reaches ball tilts of 60 deg (> 45): the default recipes train only inside every limit
    (checked here against the Pinocchio path, an independent evaluation), the paper's recipe on the whole box; a
    box that is safe everywhere (stewart_sim) gives the same poses either way."""
    from pkpmp.kinematics.safety import SafetyModel, safety_model
    from pkpmp.learn.data import self_supervised_dataset

    sps6 = load_robot("sps6_prototype")
    inside = self_supervised_dataset(sps6, 400, seed=2, within_limits=True)
    whole = self_supervised_dataset(sps6, 400, seed=2)
    reference = SafetyModel(sps6, path="pinocchio")  # its generated collision capsules are another model: not compared
    cols = [k for k, c in enumerate(reference.constraints) if c.kind != "collision"]
    assert (reference.margins(inside.pose[:150]).numpy()[:, cols] >= -1e-9).all()
    model = safety_model(sps6)
    assert (model.margins(inside.pose) >= 0).all() and (model.margins(whole.pose) < 0).any()
    assert "inside every limit:" in inside.source and "% of the box" in inside.source
    assert not RECIPES["paper"].within_limits and all(r.within_limits for k, r in RECIPES.items() if k != "paper")
    stewart = load_robot("stewart_sim")
    a, b = (self_supervised_dataset(stewart, 300, seed=5, within_limits=w) for w in (True, False))
    assert torch.equal(a.pose, b.pose)


@pytest.mark.parametrize("kind", ["ann", "pinn", "ann_paper", "pinn_paper"])
def test_the_one_pose_kernel_is_the_batched_model(kind):
    robot = load_robot("sps6_prototype")
    model = build_model(robot, kind).double()
    T = torch.as_tensor(sample_workspace(robot, 4, seed=6))
    q, J = model.q_a_and_J_inv(T)
    kernel = model.pose_kernel()
    for i in range(len(T)):
        qk, Jk = kernel(T[i].numpy())
        np.testing.assert_allclose(qk, q[i].numpy(), atol=1e-12, rtol=0)
        np.testing.assert_allclose(Jk, J[i].numpy(), atol=1e-10, rtol=0)


def test_the_papers_networks_see_raw_millimetres_and_degrees_and_their_loss_is_in_millimetres(tmp_path):
    """ann_paper feeds the pose as the authors' code holds it (mm, degrees) to the network's first layer, and its
    loss squares millimetres; pkpmp's ann feeds [-1, 1] and squares fractions of the stroke."""
    robot = load_robot("sps6_prototype")
    T = torch.as_tensor(sample_workspace(robot, 8, seed=1))
    seen = {}
    for kind in ("ann", "ann_paper", "pinn_paper"):
        model = build_model(robot, kind).double()
        first = model.net[0]
        first.register_forward_hook(lambda m, x, y, k=kind: seen.update({k: x[0].detach().clone()}))
        model.q_a(T)
    z = T[:, 2].numpy()
    np.testing.assert_allclose(seen["ann_paper"][:, 2].numpy(), z * 1e3)
    np.testing.assert_allclose(seen["ann_paper"][:, 3:].numpy(), np.degrees(T[:, 3:].numpy()))
    assert seen["ann"].abs().max() <= 1.0 + 1e-9
    assert seen["pinn_paper"].abs().max() > 500  # P_g in mm: the platform is a metre up
    model = build_model(robot, "ann_paper")
    q = torch.zeros(1, 6)
    assert model.loss_residual(q + 1e-3, q).numpy() == pytest.approx(np.ones((1, 6)))  # 1 mm -> 1
    res = train_schema(robot, model, TINY, seed=0, progress=False)
    loaded = load_schema(save_schema(res, tmp_path / "a.pt"), robot)
    assert loaded.kind == "ann_paper"
    torch.testing.assert_close(loaded.q_a(T.float()), res.model.q_a(T.float()), rtol=0, atol=0)
