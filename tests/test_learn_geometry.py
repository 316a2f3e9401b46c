"""The PINN with learnable geometry: a fresh model is the closed form, its chain-rule Jacobian is autograd's, and
trained from pairs measured on a simulated true robot it matches that robot's leg lengths (the truth, not the
measurements) at fresh poses within micrometres."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pkpmp.calibration.truth import simulated_truth
from pkpmp.cli import main
from pkpmp.errors import PkpmpError
from pkpmp.kinematics import ClosedFormKinematics
from pkpmp.kinematics.sampling import sample_workspace
from pkpmp.learn import build_model, load_schema
from pkpmp.learn.data import Dataset
from pkpmp.learn.geometry import train_geometry_schema
from pkpmp.robot.loader import load_robot


@pytest.mark.parametrize("name", ["stewart_sim", "sps6_prototype", "cad_hexapod"])
def test_a_fresh_geometry_pinn_is_the_closed_form_and_its_jacobian_matches_central_differences(name):
    robot = load_robot(name)
    model = build_model(robot, "pinn_geometry")
    T = torch.as_tensor(sample_workspace(robot, 30, seed=3))
    q, J = ClosedFormKinematics(robot).q_a_and_J_inv(T)
    q_m, J_m = model.q_a_and_J_inv(T)
    assert float((q - q_m).abs().max()) < 1e-12 and float((J - J_m).abs().max()) < 1e-12
    with torch.no_grad():  # any weights and geometry: autograd's J_inv against central differences of q_a
        for p in model.parameters():
            p.add_(1e-3 * torch.randn_like(p) if p.dim() < 2 or p.shape[-1] == 3 else 0.3 * torch.randn_like(p))
    _, J_a = model.q_a_and_J_inv(T[:5])
    h = 1e-6
    with torch.no_grad():
        J_fd = torch.stack(
            [(model.q_a(T[:5] + h * e) - model.q_a(T[:5] - h * e)) / (2 * h) for e in torch.eye(robot.n_pose).double()],
            dim=-1,
        )
    assert float((J_a - J_fd).abs().max()) < 1e-7 * float(J_fd.abs().max())
    q_k, J_k = model.pose_kernel()(T[0].numpy())
    assert np.abs(q_k - model.q_a(T[:1])[0].detach().numpy()).max() < 1e-14
    assert np.abs(J_k - J_a[0].numpy()).max() < 1e-13


@pytest.mark.slow  # 200 pairs, stage 2 tried and left at zero: several seconds
def test_learned_geometry_matches_the_true_robot_within_five_micrometres():
    """The issue's target: the true Stewart platform of the calibration benchmark (seed 0: centres +-2 mm, zeros
    +-1 mm, tilts +-2 mrad), 200 pairs with 10 um / 20 urad tracker noise: leg lengths within 5 um RMS of the truth
    at 200 fresh poses (the nominal model is off by a millimetre; measured 2.5 um, as the parametric fit)."""
    torch.set_num_threads(1)
    robot = load_robot("stewart_sim")
    truth = simulated_truth(robot, seed=0)
    poses, q = truth.measure(200, seed=1)
    result = train_geometry_schema(robot, Dataset(torch.as_tensor(poses), torch.as_tensor(q), None, "truth"))
    T = sample_workspace(robot, 200, seed=99)
    truth_q = truth.true_q_a(T)
    rms = lambda a: float(np.sqrt(np.mean((a - truth_q) ** 2)))  # noqa: E731
    nominal = rms(ClosedFormKinematics(robot).q_a(torch.as_tensor(T)).numpy())
    learned = rms(result.model.q_a(torch.as_tensor(T)).detach().numpy())
    assert nominal > 5e-4 and learned < 5e-6, (nominal, learned)
    fit = result.extra["geometry"]
    assert fit.rms_after < 2e-5 < fit.rms_before and np.all(fit.sigma > 0) and len(fit.names) == 42


def test_a_learned_geometry_written_as_a_description_is_the_same_machine():
    """The learned geometry written into the description (calibrate's parameters: closure frames, joint origins,
    encoder zeros) loads, and its closed form gives the model's leg lengths (1e-12) -- within 5 um of the truth."""
    from pkpmp.calibration.learned import learned_description
    from pkpmp.robot.loader import parse_robot

    torch.set_num_threads(1)
    for name in ("stewart_sim", "sps6_prototype"):
        robot = load_robot(name)
        truth = simulated_truth(robot, seed=0)
        poses, q = truth.measure(200, seed=1)
        data = Dataset(torch.as_tensor(poses), torch.as_tensor(q), None, "truth")
        model = train_geometry_schema(robot, data, residual_epochs=0).model
        written = parse_robot(learned_description(model, note="a -- note"), source="learned")
        T = torch.as_tensor(sample_workspace(robot, 50, seed=5))
        q_written = ClosedFormKinematics(written).q_a(T)
        assert float((q_written - model.q_a(T).detach()).abs().max()) < 1e-12
        assert float(np.sqrt(np.mean((q_written.numpy() - truth.true_q_a(T.numpy())) ** 2))) < 5e-6


@pytest.mark.slow  # 800 pairs, a residual network: 20 s
def test_the_residual_network_learns_a_screw_lead_error_and_a_compliance_to_two_micrometres():
    """The issue's second target: the same truth plus a 20 um screw-lead error (lead 0.1 m) and a compliance of
    2e-7 m/N under a 50 kg payload, 800 pairs: within 2 um RMS of what the drives of the true machine report at
    200 fresh poses (geometry alone: 14.6 um; measured 1.8 um), the residual kept."""
    torch.set_num_threads(1)
    robot = load_robot("stewart_sim")
    truth = simulated_truth(robot, seed=0)
    errors = {"screw_amplitude": 2e-5, "screw_lead": 0.1, "compliance": 2e-7}
    poses, q = truth.measure(800, seed=1, **errors)
    result = train_geometry_schema(robot, Dataset(torch.as_tensor(poses), torch.as_tensor(q), None, "truth"))
    T = sample_workspace(robot, 200, seed=99)
    err = result.model.q_a(torch.as_tensor(T)).detach().numpy() - truth.reported_q_a(T, **errors)
    assert result.extra["residual_kept"] and float(np.sqrt(np.mean(err**2))) < 2e-6


@pytest.mark.slow  # trains, then a PMP move with the checkpoint
def test_train_learn_geometry_from_a_csv_then_move_with_the_checkpoint(tmp_path, capsys):
    """``pkpmp train stewart_sim --model pinn --data PAIRS.csv --learn-geometry --out p.pt`` on pairs measured from
    a perturbed robot (pkpmp.calibration.truth, seed 0), then ``pkpmp move --schema p.pt``; the checkpoint loads
    back as the same schema, ``pkpmp evaluate --truth`` scores it against the true machine; without --data it learns
    the description's geometry; another model or a robot without length legs is refused."""
    robot = load_robot("stewart_sim")
    truth = simulated_truth(robot, seed=0)
    poses, q = truth.measure(200, seed=1)
    csv = tmp_path / "pairs.csv"
    header = ",".join([*robot.pose_names, *[f"q{i + 1}" for i in range(robot.n_act)]])
    np.savetxt(csv, np.hstack([poses, q]), delimiter=",", header=header, comments="", fmt="%.12g")
    ckpt = tmp_path / "p.pt"
    args = ["train", "stewart_sim", "--model", "pinn", "--data", str(csv), "--learn-geometry", "--out", str(ckpt),
            "--description", str(tmp_path / "learned.urdf")]  # fmt: skip
    assert main(args) == 0
    assert main(["check", str(tmp_path / "learned.urdf"), "--poses", "20"]) == 0
    out = capsys.readouterr().out
    assert "learned geometry: 42 parameters" in out and "trained pinn_geometry" in out
    model = load_schema(ckpt, robot)
    T = torch.as_tensor(sample_workspace(robot, 50, seed=7))
    again = train_geometry_schema(robot, Dataset(torch.as_tensor(poses), torch.as_tensor(q), None, "truth"))
    assert float((model.q_a(T) - again.model.q_a(T)).abs().max()) < 1e-9  # the CSV's 12 digits
    assert float(np.sqrt(np.mean((model.q_a(T).detach().numpy() - truth.true_q_a(T.numpy())) ** 2))) < 5e-6
    move = ["move", "stewart_sim", "--schema", str(ckpt), "--target-pose", "0.01", "0", "0.46", "0", "2", "0"]
    assert main([*move, "--out", str(tmp_path / "m")]) == 0
    assert "status ok" in capsys.readouterr().out
    true_urdf = tmp_path / "truth.urdf"
    true_urdf.write_text(truth.true.urdf_xml)
    assert main(["evaluate", "stewart_sim", str(ckpt), "--poses", "500", "--truth", str(true_urdf)]) == 0
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("against the truth"))
    assert float(line.split()[4]) < 0.005  # RMSE in mm: the machine, not the description
    assert main(["train", "stewart_sim", "--model", "ann", "--learn-geometry", "--out", str(tmp_path / "x.pt")]) == 2
    assert "use --model pinn" in capsys.readouterr().err
    # without --data: the description's own labels; the fit is the description's geometry
    quick = ["--recipe", "quick", "--samples", "2000", "--epochs", "2", "--out", str(tmp_path / "s.pt")]
    assert main(["train", "stewart_sim", "--learn-geometry", *quick]) == 0
    assert main(["evaluate", "stewart_sim", str(tmp_path / "s.pt"), "--poses", "500"]) == 0
    inside = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("in workspace"))
    assert float(inside.split()[3]) < 1e-6  # mm
    with pytest.raises(PkpmpError, match="length legs"):
        build_model(load_robot("delta_rotary"), "pinn_geometry")
