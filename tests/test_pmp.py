"""PMP engine: references, convergence, 1/K tracking, stability check, divergence guard, FK cross-check."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import central_targets

from pkpmp import solve_fk
from pkpmp.kinematics import ClosedFormKinematics
from pkpmp.pmp import PMPConfig, UnstableGainError, compute_metrics, min_jerk, run_pmp


@pytest.fixture(scope="module")
def sps6():
    # Targets in the central 20 % of the workspace box (far targets can leave the region where the
    # start-pose metric admittance is stable at high K).
    return central_targets("sps6_prototype", 8, seed=11, fraction=0.2)


def test_min_jerk_endpoints_and_rate_by_differences():
    t = torch.linspace(0, 2.0, 2001, dtype=torch.float64)
    s, ds = min_jerk(t, 1.5)
    assert s[0] == 0 and s[-1] == 1 and ds[-1] == 0
    fd = torch.gradient(s, spacing=(t,))[0]
    torch.testing.assert_close(ds[5:-5], fd[5:-5], atol=2e-5, rtol=0)
    with pytest.raises(ValueError, match="tau must be a positive number"):
        min_jerk(t, 0.0)


@pytest.mark.parametrize("K", [20.0, 100.0, 300.0])
def test_analytic_pmp_reaches_target_in_float64(sps6, K):
    robot, cf, q_t, poses = sps6
    res = run_pmp(cf, q_t, torch.as_tensor(robot.home_pose), PMPConfig(K=K))
    assert res.ok.all(), res.status
    m = compute_metrics(res, cf)
    assert m.final_mad.max() < 1e-12  # metres: 1e-9 mm
    torch.testing.assert_close(res.final_pose, poses, atol=1e-9, rtol=0)
    assert torch.isfinite(res.pose).all() and torch.isfinite(res.q_a).all()


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_tracking_residual_falls_as_one_over_K(sps6):
    robot, cf, q_t, _ = sps6
    Ks = np.array([5.0, 20.0, 40.0, 100.0, 200.0, 300.0])
    mae = []
    for K in Ks:
        res = run_pmp(cf, q_t, torch.as_tensor(robot.home_pose), PMPConfig(K=K, duration=1.5))
        mae.append(compute_metrics(res, cf).tracking_mae.mean())
    slope = np.polyfit(np.log(Ks), np.log(mae), 1)[0]
    assert slope == pytest.approx(-1.0, abs=0.05)


def test_unstable_gain_refused_with_largest_stable_gain(sps6):
    robot, cf, q_t, _ = sps6
    with pytest.raises(UnstableGainError, match=r"largest stable gain for this dt is K < 500"):
        run_pmp(cf, q_t, torch.as_tensor(robot.home_pose), PMPConfig(K=600.0))
    # With a smaller step the same gain is accepted.
    res = run_pmp(cf, q_t[:2], torch.as_tensor(robot.home_pose), PMPConfig(K=600.0, dt=0.002, duration=3.0))
    assert res.ok.all()


class _BrokenForSample:
    """A badly trained schema: correct except NaN Jacobian rows for batch index 1."""

    def __init__(self, cf):
        self.cf, self.robot = cf, cf.robot

    def q_a(self, pose):
        return self.cf.q_a(pose)

    def J_inv(self, pose):
        J = self.cf.J_inv(pose).clone()
        J[1] = float("nan")
        return J

    def q_a_and_J_inv(self, pose):
        return self.q_a(pose), self.J_inv(pose)


@pytest.mark.parametrize("check", [True, False])
@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_guard_stops_one_sample_and_keeps_the_others(sps6, check):
    robot, cf, q_t, _ = sps6
    home = torch.as_tensor(robot.home_pose)
    res = run_pmp(_BrokenForSample(cf), q_t[:4], home, PMPConfig(K=100.0, check_stability=check))
    assert res.status[1] == "diverged: non-finite J_inv from the schema at the start pose at step 0"
    assert res.valid_steps[1] == 0 and (res.pose[:, 1] == home).all()
    assert [s for i, s in enumerate(res.status) if i != 1] == ["ok"] * 3
    assert torch.isfinite(res.pose).all() and torch.isfinite(res.q_a).all()
    # the conditioning is NaN exactly where the schema's J_inv is (row 1 of the flattened poses)
    assert np.isnan(res.conditioning).sum() == 1 and np.isnan(res.conditioning[0, 1])


class _NaNBeyond:
    """A schema whose J_inv is NaN once the platform has risen 2 mm above home (mid-way to the target)."""

    def __init__(self, cf):
        self.cf, self.robot = cf, cf.robot
        self.z = float(cf.robot.home_pose[2]) + 0.002

    def q_a(self, pose):
        return self.cf.q_a(pose)

    def J_inv(self, pose):
        J = self.cf.J_inv(pose)
        return torch.where((pose[..., 2] > self.z)[..., None, None], torch.nan, J)

    def q_a_and_J_inv(self, pose):
        return self.q_a(pose), self.J_inv(pose)


@pytest.mark.parametrize("batch", [1, 3])
def test_guard_names_a_nan_jacobian_mid_way(sps6, batch):
    robot, cf, _, _ = sps6
    home = torch.as_tensor(robot.home_pose)
    up = home.clone()
    up[2] += 0.02
    res = run_pmp(_NaNBeyond(cf), cf.q_a(up).expand(batch, -1), home, PMPConfig(K=100.0, duration=2.0))
    for s, k in zip(res.status, res.valid_steps):
        assert s == f"diverged: non-finite J_inv from the schema at step {k + 1}" and 0 < k < res.time.numel() - 1
    assert torch.isfinite(res.pose).all() and (res.pose[:, :, 2] <= float(up[2])).all()


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_unstable_run_never_produces_nan(sps6):
    robot, cf, q_t, _ = sps6
    res = run_pmp(cf, q_t, torch.as_tensor(robot.home_pose), PMPConfig(K=900.0, check_stability=False))
    assert not res.ok.any()
    assert all(s.startswith("diverged") for s in res.status)
    assert torch.isfinite(res.pose).all() and torch.isfinite(res.q_a).all()


def test_final_pose_agrees_with_casadi_fk(sps6):
    robot, cf, q_t, _ = sps6
    res = run_pmp(cf, q_t, torch.as_tensor(robot.home_pose), PMPConfig(K=100.0))
    fk = solve_fk(robot, q_t.numpy())
    assert fk.ok.all()
    np.testing.assert_allclose(res.final_pose.numpy(), fk.pose, atol=1e-9, rtol=0)


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_damping_and_other_mappings_also_converge(sps6):
    robot, cf, q_t, _ = sps6
    for cfg in (
        PMPConfig(K=100.0, D=0.5, B_Q=0.1),
        PMPConfig(K=100.0, mapping="dls", dls_lambda=1e-4),
        PMPConfig(K=100.0, admittance="metric"),
    ):
        res = run_pmp(cf, q_t, torch.as_tensor(robot.home_pose), cfg)
        assert res.ok.all(), (cfg, res.status)
        assert compute_metrics(res, cf).final_mad.max() < 1e-9


def test_integrated_feedback_drifts_by_euler_error(sps6):
    """The paper's Step 5 integrates q_a += J dT dt: q_a reaches the target, but the pose drifts
    from it by the first-order integration error (micrometres at dt = 4 ms), unlike model feedback."""
    robot, cf, q_t, _ = sps6
    res = run_pmp(cf, q_t, torch.as_tensor(robot.home_pose), PMPConfig(K=100.0, feedback="integrated"))
    assert res.ok.all()
    m = compute_metrics(res, cf)
    assert 1e-8 < m.final_mad.max() < 1e-5
    torch.testing.assert_close(res.q_a[-1], q_t, atol=1e-12, rtol=0)


def test_bad_targets_refused(sps6):
    robot, cf, q_t, _ = sps6
    bad = q_t[0].clone()
    bad[2] = float("nan")
    with pytest.raises(Exception, match="not finite"):
        run_pmp(cf, bad, torch.as_tensor(robot.home_pose))
    bad[2] = robot.actuators[2].upper + 0.05
    with pytest.raises(Exception, match=r"leg3_actuator = .* outside"):
        run_pmp(cf, bad, torch.as_tensor(robot.home_pose))


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_terminal_attractor_time_base_and_vtgs_reach_target(sps6):
    robot, cf, q_t, _ = sps6
    for cfg in (
        PMPConfig(K=1.0, reference="constant", time_base="terminal_attractor"),
        PMPConfig(K=100.0, reference="vtgs"),
    ):
        res = run_pmp(cf, q_t, torch.as_tensor(robot.home_pose), cfg)
        assert res.ok.all(), (cfg, res.status)
        assert compute_metrics(res, cf).final_mad.max() < 1e-9


def test_explicit_pose_primitive_reference_is_tracked(sps6):
    from pkpmp.pmp import pose_reference_to_actuator, primitive_sequence

    robot, cf, _, _ = sps6
    home = torch.as_tensor(robot.home_pose)
    t, T_ref, dT_ref = primitive_sequence(
        "CBA", home, 0.004, 1.0, {"A": (0.02, 0.05), "B": (0.02, 0.05), "C": (0.03,)}, cycles=1.0
    )
    q_ref, dq_ref = pose_reference_to_actuator(cf, T_ref, dT_ref)
    cfg = PMPConfig(K=200.0, duration=float(t[-1]))
    res = run_pmp(cf, q_ref[-1], home, cfg, reference=(q_ref, dq_ref))
    assert res.ok.all()
    # First-order lag: the pose follows the primitive within rate / K.
    lag = (dT_ref[:, :3].norm(dim=-1).max() / 200.0).item()
    assert (res.pose[:, 0, :3] - T_ref[:, :3]).norm(dim=-1).max() < 3 * lag + 1e-6


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_float32_run(sps6):
    robot, cf, q_t, _ = sps6
    res = run_pmp(cf, q_t.float(), torch.as_tensor(robot.home_pose).float(), PMPConfig(K=100.0))
    assert res.pose.dtype == torch.float32 and res.ok.all()
    # float32 resolution of ~1.3 m legs is ~1e-7 m.
    assert compute_metrics(res, cf).final_mad.max() < 1e-6


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_learned_schema_metrics_against_independent_replay(sps6):
    """A schema with a slightly wrong geometry: its deviation from the analytic replay is measured."""
    from pkpmp.robot import designs, parse_robot

    robot, cf, q_t, _ = sps6
    d = designs.BUNDLED["sps6_prototype"]()
    wrong = parse_robot(designs.LinearLegDesign(**{**d.__dict__, "platform_radius": d.platform_radius + 0.002}).urdf())
    schema = ClosedFormKinematics(wrong)
    res = run_pmp(schema, q_t, torch.as_tensor(robot.home_pose), PMPConfig(K=100.0))
    m = compute_metrics(res, cf, schema=schema)
    replay = (schema.q_a(res.pose) - cf.q_a(res.pose)).abs().amax(-1)
    np.testing.assert_allclose(m.internal_deviation, replay.amax(0).numpy(), rtol=1e-12)
    np.testing.assert_allclose(m.model_discrepancy, replay[-1].numpy(), rtol=1e-12)
    assert (m.model_discrepancy > 1e-5).all()  # a 2 mm radius error is visible at every target
    # The schema reached its own idea of the target, so the analytic final error is the discrepancy.
    np.testing.assert_allclose(m.final_mad, m.model_discrepancy, rtol=1e-6, atol=1e-12)
    assert (m.J_rel_error > 0).all() and (m.J_rel_error < 0.05).all()


def test_fk_cross_check_and_exports(sps6, tmp_path):
    from pkpmp.pmp import conditioning_along, fk_cross_check, write_csv, write_npz
    from pkpmp.pmp.plots import plot_motion, plot_tracking

    robot, cf, q_t, _ = sps6
    res = run_pmp(cf, q_t[:3], torch.as_tensor(robot.home_pose), PMPConfig(K=100.0, duration=2.0))
    x = fk_cross_check(robot, res)
    assert x.fk_ok.all() and x.same_mode.all()
    assert x.position_disagreement.max() < 1e-9 and x.rotation_disagreement.max() < 1e-9
    cond = conditioning_along(res, cf)
    assert cond.shape == (res.pose.shape[0], 3) and ((cond > 0) & (cond <= 1)).all()
    np.testing.assert_array_equal(res.conditioning, cond)  # the run's own schema is cf
    csv = write_csv(res, robot, tmp_path / "traj.csv")
    header = csv.read_text().splitlines()[0]
    assert "units: t [s], sample [1], x [m]" in header and "roll [rad]" in header and "q1 [m]" in header
    data = np.loadtxt(csv, delimiter=",")
    np.testing.assert_allclose(data[data[:, 1] == 2][:, 2:8], res.pose[:, 2].numpy(), rtol=1e-10, atol=1e-12)
    assert csv.read_text().splitlines()[1].endswith(",cond") and header.endswith("cond [1]")
    np.testing.assert_allclose(data[data[:, 1] == 2][:, -1], cond[:, 2], rtol=1e-10)
    z = np.load(write_npz(res, robot, tmp_path / "traj.npz"))
    np.testing.assert_array_equal(z["q_a"], res.q_a.numpy())
    np.testing.assert_array_equal(z["conditioning"], cond)
    assert '"robot": "sps6_prototype"' in str(z["units"])
    for p in (
        plot_motion(res, robot, tmp_path / "fig3.png"),
        plot_tracking({"analytic": res}, robot, tmp_path / "fig5.png"),
    ):
        assert p.read_bytes()[:4] == b"\x89PNG"


def test_a_push_moves_the_equilibrium_by_the_wrench_admittance_and_the_motion_recovers():
    """Holding home with K = 100, a 10 N push along x for 1.5 s: the platform yields to A_w f / K = 0.1 mm (the
    metric admittance makes the spring's pose stiffness K, to first order) and comes back when it ends. A wrench
    of the wrong shape is one clear error; an admittance unstable against a stated environment is refused."""
    from pkpmp import load_robot
    from pkpmp.errors import ConfigError

    robot = load_robot("stewart_sim")
    cf = ClosedFormKinematics(robot)
    home = torch.as_tensor(robot.home_pose)
    cfg = PMPConfig(K=100.0, duration=4.0, reference="constant")

    def push(k, pose):
        w = torch.zeros_like(pose)
        if 250 <= k < 625:  # 1.0 s to 2.5 s
            w[:, 0] = 10.0
        return w

    res = run_pmp(cf, cf.q_a(home[None]), home, cfg, wrench=push)
    x = res.pose[:, 0, 0].numpy()
    yielded = x[int(2.4 / 0.004)]
    assert yielded == pytest.approx(cfg.wrench_admittance * 10.0 / 100.0, rel=0.02)
    assert np.abs(res.pose[int(2.4 / 0.004), 0, 1:].numpy() - robot.home_pose[1:]).max() < 1e-6
    assert abs(x[-1]) < 1e-7 and res.status == ("ok",)
    with pytest.raises(ConfigError, match="the wrench callback must return"):
        run_pmp(cf, cf.q_a(home[None]), home, cfg, wrench=lambda k, pose: torch.zeros(3))
    with pytest.raises(UnstableGainError, match="largest stable wrench_admittance is 0.25"):
        PMPConfig(wrench_admittance=1.0, environment_stiffness=1000.0)


class _ScaledJacobian:
    """The closed form with ``J_inv`` divided by ``c``: in the paper's loop (measured leg lengths) the step's
    eigenvalue is ``1 - dt K c``, while the schema's own stability check sees ``1 - dt K``."""

    def __init__(self, robot, c: float):
        from pkpmp.kinematics import ClosedFormKinematics

        self.robot, self.base, self.c = robot, ClosedFormKinematics(robot), c

    def q_a(self, pose):
        return self.base.q_a(pose)

    def J_inv(self, pose):
        return self.base.J_inv(pose) / self.c

    def q_a_and_J_inv(self, pose):
        q, J = self.base.q_a_and_J_inv(pose)
        return q, J / self.c

    def pose_kernel(self):
        kernel = self.base.pose_kernel()
        return lambda T: (lambda q, J: (q, J / self.c))(*kernel(T))


@pytest.mark.parametrize("batch", [1, 2])  # the one-robot numpy loop and the batched tensor loop
def test_a_bounded_oscillation_is_stopped_as_diverged_and_a_ringing_one_is_not(batch):
    """A wrong J_inv puts explicit Euler's eigenvalue at -1.1 (c = 5.25 at dt K = 0.4): the step reverses every
    period; the guard stops it ("oscillating") within the error bound that alone would let it ring for long.
    At -0.8 (c = 4.5) the ringing decays and the motion ends ok at its target."""
    from pkpmp import load_robot
    from pkpmp.kinematics import ClosedFormKinematics

    robot = load_robot("stewart_sim")
    analytic = ClosedFormKinematics(robot)
    T_t = torch.tensor([[0.01, -0.01, 0.47, 0.02, 0.0, 0.03]] * batch, dtype=torch.float64)
    cfg = PMPConfig(K=100.0, dt=0.004, duration=3.0, tau=1.0, feedback="measured")
    home = torch.as_tensor(robot.home_pose)
    runs = {}
    for c in (5.25, 4.5):
        runs[c] = run_pmp(_ScaledJacobian(robot, c), pose0=home, cfg=cfg, target_pose=T_t,
                          measure=lambda k, T: analytic.q_a(T), q0=analytic.q_a(home))  # fmt: skip
    stopped = runs[5.25]
    assert all(s.startswith("diverged: oscillating") for s in stopped.status), stopped.status
    assert (stopped.valid_steps < cfg.steps).all() and torch.isfinite(stopped.q_a).all()
    ringing = runs[4.5]
    assert ringing.status == ("ok",) * batch
    assert float((analytic.q_a(ringing.pose[-1]) - ringing.q_target).abs().max()) < 1e-9
