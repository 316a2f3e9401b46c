"""Calibration against a known truth: a simulated true robot (pkpmp.calibration.truth) measured with tracker
noise, identified from the nominal description, and compared with the truth -- the actuator coordinates at
fresh poses and every identified parameter within its uncertainty. The identification Jacobian is checked
against central differences of the whole model (re-assembled at each changed geometry).
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
import torch

import pkpmp
from pkpmp.calibration import CalibrationError, identify
from pkpmp.calibration.identify import assemble_at_poses, identification_jacobian
from pkpmp.calibration.parameters import apply_parameters, candidate_parameters
from pkpmp.calibration.plan import plan_poses
from pkpmp.calibration.residual import HybridSchema, fit_residual, load_residual
from pkpmp.calibration.truth import simulated_truth
from pkpmp.cli import main
from pkpmp.errors import InputFileError
from pkpmp.kinematics import ClosedFormKinematics, PinocchioKinematics
from pkpmp.kinematics.crosscheck import cross_check
from pkpmp.learn.data import save_measured
from pkpmp.robot.loader import load_robot, parse_robot


@functools.cache
def _case(name: str, n: int = 120, seed: int = 0):
    robot = load_robot(name)
    truth = simulated_truth(robot, seed=seed)
    poses, q = truth.measure(n, seed=seed + 1)
    return robot, truth, poses, q, identify(robot, poses, q)


def _vs_truth(truth, robot: pkpmp.Robot, n: int = 100) -> float:
    T = pkpmp.sample_workspace(truth.nominal, n, seed=99)
    q_true = truth.true_q_a(T)
    q = PinocchioKinematics(robot).assemble(T).q_a
    ok = np.isfinite(q_true).all(1)
    return float(np.sqrt(np.mean((q[ok] - q_true[ok]) ** 2)))


def test_the_identification_jacobian_is_the_derivative_of_the_assembled_model():
    robot = load_robot("stewart_sim")
    params = candidate_parameters(robot)
    picks = [0, 7, 30, 60, 100]  # an encoder zero, closure points, joint origins and a tilt
    T = pkpmp.sample_workspace(robot, 4, seed=2)
    zero = np.zeros(len(params))
    mech = robot.build_mechanism(*apply_parameters(robot, params, zero))
    qs, stacks, _ = assemble_at_poses(mech, T, np.broadcast_to(robot.home_q, (len(T), robot.model.nq)))
    J = identification_jacobian(robot, params, zero, qs, stacks)
    for k in picks:
        h = 1e-6
        qa = []
        for sign in (1.0, -1.0):
            v = zero.copy()
            v[k] = sign * h
            m = robot.build_mechanism(*apply_parameters(robot, params, v))
            qa.append(assemble_at_poses(m, T, qs)[2])
        fd = ((qa[0] - qa[1]) / (2 * h)).ravel()
        np.testing.assert_allclose(J[:, k], fd, atol=1e-7, rtol=0, err_msg=params[k].name)


@pytest.mark.slow
def test_a_stewart_platform_gets_the_classic_42_parameters_and_reaches_the_noise_floor():
    robot, truth, poses, q, cal = _case("stewart_sim")
    families = [p.family for p in cal.parameters]
    assert len(cal.parameters) == 42
    counts = [families.count(f) for f in ("encoder zero", "closure frame", "joint origin")]
    assert counts == [6, 18, 18]
    assert _vs_truth(truth, robot) > 5e-4  # the nominal model is millimetres off
    assert _vs_truth(truth, cal.calibrated_robot()) < 5e-6  # <= 5 um RMS against the truth
    z = (cal.values - truth.true_values(cal.parameters)) / cal.sigma
    assert np.mean(np.abs(z) < 3) >= 0.95 and np.abs(z).max() < 5
    assert "actuator.zero" in cal.weakest[0] and "u1.z" in cal.weakest[0]  # base joint along the leg ~ zero
    assert cal.heldout_after < 2e-5 < cal.heldout_before
    assert "42 identifiable parameters" in cal.report()


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_the_calibrated_description_runs_everything():
    robot, truth, poses, q, cal = _case("stewart_sim")
    cr = cal.calibrated_robot()
    T = pkpmp.sample_workspace(cr, 30, seed=4)
    cf = ClosedFormKinematics(cr).q_a(torch.as_tensor(T)).numpy()  # the closed form still applies
    np.testing.assert_allclose(cf, PinocchioKinematics(cr).assemble(T).q_a, atol=1e-10, rtol=0)
    assert cross_check(cr, n_poses=20).agrees
    target = cr.home_pose + 0.5 * (cr.workspace_upper - cr.home_pose)
    res = pkpmp.run_pmp(ClosedFormKinematics(cr), target_pose=torch.as_tensor(target), cfg=pkpmp.PMPConfig())
    assert res.status == ("ok",)
    np.testing.assert_allclose(truth.true_q_a(res.final_pose.numpy()), res.q_a[-1].numpy(), atol=1e-5)


@pytest.mark.slow
def test_sps6_prototype_and_the_rotary_delta_have_their_own_sets():
    robot, truth, _, _, cal = _case("sps6_prototype")
    assert len(cal.parameters) == 42 and _vs_truth(truth, cal.calibrated_robot()) < 5e-6
    robot, truth, _, _, cal = _case("delta_rotary", n=150)
    assert 20 <= len(cal.parameters) < 42
    assert _vs_truth(truth, cal.calibrated_robot()) < 0.02 * _vs_truth(truth, robot)


@pytest.mark.slow
def test_a_robust_loss_keeps_outliers_from_pulling_the_fit():
    robot = load_robot("stewart_sim")
    truth = simulated_truth(robot, seed=5)
    poses, q = truth.measure(120, seed=6, outliers=6, outlier_size=2e-3)
    plain = identify(robot, poses, q)
    robust = identify(robot, poses, q, robust=True)
    assert robust.outliers >= 6
    assert _vs_truth(truth, robust.calibrated_robot()) < 0.5 * _vs_truth(truth, plain.calibrated_robot())


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_planned_poses_observe_better_than_random_ones():
    plan = plan_poses(load_robot("stewart_sim"), n=40, candidates=300)
    assert plan.n_parameters == 42 and len(plan.poses) == 40
    assert plan.o1 > plan.random_o1 and plan.condition < plan.random_condition


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_bad_data_is_refused_with_what_to_do(tmp_path, capsys):
    robot, truth, poses, q, _ = _case("stewart_sim")
    bad = q.copy()
    bad[[3, 8]] = np.nan
    with pytest.raises(InputFileError, match=r"rows \[3, 8\] contain non-finite values"):
        identify(robot, poses, bad)
    with pytest.raises(CalibrationError, match="measure at least 8 poses"):
        identify(robot, poses[:12], q[:12], holdout=0.5)
    same = np.repeat(poses[:1], 60, axis=0)
    with pytest.raises(CalibrationError, match="cannot identify .* parameters that poses spread over the workspace"):
        identify(robot, same, np.repeat(q[:1], 60, axis=0))
    with pytest.raises(CalibrationError, match="did not converge in 1 Levenberg-Marquardt iterations"):
        identify(robot, poses, q, max_iter=1)
    with pytest.raises(InputFileError, match="check the units"):
        identify(robot, poses, q * 1e3)  # millimetres
    data = save_measured(robot, tmp_path / "m.csv", poses[:12], q[:12])
    out = tmp_path / "cal.urdf"
    assert main(["calibrate", "stewart_sim", str(data), "--holdout", "0.5", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "measure at least" in err and not out.exists()


@pytest.mark.slow
def test_the_command_writes_a_description_that_loads(tmp_path, capsys):
    robot, truth, poses, q, _ = _case("stewart_sim")
    data = save_measured(robot, tmp_path / "m.npz", poses, q)
    out = tmp_path / "cal.urdf"
    assert main(["calibrate", "stewart_sim", str(data), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "42 identifiable parameters" in text and "+-" in text
    cr = parse_robot(out.read_text())
    assert _vs_truth(truth, cr) < 5e-6
    assert "+-" in (tmp_path / "cal_report.txt").read_text()
    assert any(a.zero != 0 for a in cr.actuators) and cr.actuators[0].offset == robot.actuators[0].offset
    (tmp_path / "mine.urdf").write_text("the user's file")
    assert main(["calibrate", "stewart_sim", str(data), "--out", str(tmp_path / "mine.urdf")]) == 2
    assert (tmp_path / "mine.urdf").read_text() == "the user's file"
    assert main(["calibrate", "plan", "stewart_sim", "--n", "30", "--candidates", "200", "--out",
                 str(tmp_path / "poses.csv")]) == 0  # fmt: skip
    assert len((tmp_path / "poses.csv").read_text().splitlines()) == 32


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_a_purely_geometric_error_ends_with_no_residual_model():
    robot, truth, poses, q, cal = _case("stewart_sim")
    fit = fit_residual(cal.calibrated_robot(), poses, q, np.arange(0, len(poses), 5), calibration=cal)
    assert not fit.kept and fit.schema is None


def test_the_hybrid_schema_jacobian_is_its_derivative():
    robot = load_robot("stewart_sim")
    rng = np.random.default_rng(0)
    hybrid = HybridSchema(robot, 4, 1e-5 * rng.normal(size=(6, 9)), True)
    T = torch.as_tensor(pkpmp.sample_workspace(robot, 3, seed=1))
    q, J = hybrid.q_a_and_J_inv(T)
    h = 1e-6
    fd = torch.stack([(hybrid.q_a(T + h * e) - hybrid.q_a(T - h * e)) / (2 * h) for e in torch.eye(6)], -1)
    torch.testing.assert_close(J, fd, atol=1e-8, rtol=0)
    assert not torch.allclose(J, ClosedFormKinematics(robot).J_inv(T))  # the residual part is there


@pytest.mark.slow
def test_the_hybrid_halves_the_error_a_screw_and_a_compliance_leave(tmp_path):
    robot = load_robot("stewart_sim")
    truth = simulated_truth(robot, seed=0)
    kw = {"screw_amplitude": 2e-5, "screw_lead": 0.1, "compliance": 2e-7}
    poses, q = truth.measure(200, seed=1, **kw)
    data = save_measured(robot, tmp_path / "m.npz", poses, q)
    out = tmp_path / "cal.urdf"
    assert main(["calibrate", "stewart_sim", str(data), "--out", str(out), "--residual-net"]) == 0
    cr = parse_robot(out.read_text())
    hybrid = load_residual(tmp_path / "cal_residual.npz", cr)
    T = pkpmp.sample_workspace(robot, 100, seed=99)
    q_true = truth.reported_q_a(T, **kw)
    parametric = identify(robot, poses, q).calibrated_robot()
    e_par = np.sqrt(np.mean((ClosedFormKinematics(parametric).q_a(torch.as_tensor(T)).numpy() - q_true) ** 2))
    e_hyb = np.sqrt(np.mean((hybrid.q_a(torch.as_tensor(T)).numpy() - q_true) ** 2))
    assert e_hyb < 0.5 * e_par
    assert main(["move", str(out), "--schema", str(tmp_path / "cal_residual.npz"), "--target-pose", "0.01", "0",
                 "0.47", "0", "0", "0", "--duration", "2", "--out", str(tmp_path / "mv")]) == 0  # fmt: skip
