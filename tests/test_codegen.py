"""Generated C (pkpmp export c): the CasADi kinematics against the closed form, the C loop against the Python engine,
the example program against pkpmp move's trajectory.npz, the guard's stop, the refusals."""

from __future__ import annotations

import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch

from pkpmp import load_robot
from pkpmp.errors import ConfigError, InputFileError
from pkpmp.kinematics import ClosedFormKinematics, sample_workspace
from pkpmp.pmp import PMPConfig, run_pmp

HAS_CC = shutil.which("gcc") or shutil.which("cc") or shutil.which("clang")
needs_cc = pytest.mark.skipif(not HAS_CC, reason="no C compiler (gcc, cc or clang) on this machine")
#: the closed-form robots of every kind: a Stewart platform, the paper's 6-SPS, a rotary Delta, a CAD-drawn hexapod
CLOSED_FORM = ["stewart_sim", "sps6_prototype", "delta_rotary", "cad_hexapod"]


@pytest.mark.parametrize("name", CLOSED_FORM)
def test_the_casadi_kinematics_is_the_closed_form(name):
    """q_a and J_inv of the generated expressions (J by CasADi's differentiation) against pkpmp's closed form (J by
    hand): two independent derivations of the same Jacobian."""
    from pkpmp.codegen.expressions import kinematics_function

    robot = load_robot(name)
    f = kinematics_function(robot).function
    T = sample_workspace(robot, 20, seed=4)
    q, J = ClosedFormKinematics(robot).q_a_and_J_inv(torch.as_tensor(T))
    for i, t in enumerate(T):
        q_c, J_c, _, residual = (np.array(x) for x in f(t, 0))
        assert residual == 0
        np.testing.assert_allclose(q_c.ravel(), q[i].numpy(), atol=1e-12, rtol=0)
        np.testing.assert_allclose(J_c, J[i].numpy(), atol=1e-12, rtol=0)


#: mechanisms without a closed form: the generic path (the closure equations by Newton iterations)
GENERIC = ["five_bar", pytest.param("robot_delta", marks=pytest.mark.slow), "serial_parallel_leg"]


@pytest.mark.parametrize("name", GENERIC)
def test_the_generic_kinematics_is_pinocchios_assembly(name):
    """The generated Newton iterations on CasADi's closure equations (J_inv by the implicit function theorem on
    CasADi's derivatives) against Pinocchio's assembly solved to 1e-14 (its constraint Jacobians), and J_inv
    against central differences of the generated q_a: every robot of the generic kind pkpmp ships."""
    from pkpmp.codegen.expressions import kinematics_function
    from pkpmp.kinematics import PinocchioKinematics
    from pkpmp.kinematics.crosscheck import central_difference_jacobian

    robot = load_robot(name)
    kin = kinematics_function(robot)
    assert kin.iterations == 3 and kin.n_aux == len(kin.unknowns) * (1 + robot.n_pose)
    pk = PinocchioKinematics(robot)
    T = sample_workspace(robot, 8, seed=4)
    asm = pk.assemble(T, tol=1e-14)
    J_pin = pk.J_inv_constraints(asm.q)

    def solve(t, Z=None):  # from home's warm start, a few calls (pkpmp_kin's rounds)
        Z = kin.z_home if Z is None else Z
        for _ in range(5):
            q, J, Z, residual = (np.array(x) for x in kin.function(t, Z))
        return q.ravel(), J, float(residual.item())

    for i, t in enumerate(T):
        q, J, residual = solve(t)
        assert residual < 1e-14
        np.testing.assert_allclose(q, asm.q_a[i], atol=1e-12, rtol=0)
        np.testing.assert_allclose(J, J_pin[i], atol=1e-9, rtol=0)
        J_fd = central_difference_jacobian(lambda x: solve(x)[0], t, 1e-6)
        np.testing.assert_allclose(J, J_fd, atol=1e-7, rtol=0)


def _target(robot, seed: int = 3) -> np.ndarray:
    return sample_workspace(robot, 1, seed=seed)[0]


def _closed_form_c_and_python(robot, cfg: PMPConfig, folder):
    """The same motion by the C export (``run_pmp_c``) and the Python engine on the closed form; both must end ok."""
    from pkpmp.codegen import export_c, load_export
    from pkpmp.codegen.compiled import run_pmp_c

    export_c(robot, cfg, folder, without_limits=True)
    c = run_pmp_c(load_export(folder, robot), _target(robot))
    py = run_pmp(ClosedFormKinematics(robot), pose0=torch.as_tensor(robot.home_pose), cfg=cfg,
                 target_pose=torch.as_tensor(_target(robot)))  # fmt: skip
    assert c.status == py.status == ("ok",)
    for field in ("pose", "q_a", "q_ref"):
        np.testing.assert_allclose(getattr(c, field).numpy(), getattr(py, field).numpy(), atol=1e-12, rtol=0)
    return c, py


@needs_cc
@pytest.mark.parametrize("name", CLOSED_FORM)
def test_the_c_loop_gives_the_python_engines_trajectory(name, tmp_path):
    cfg = PMPConfig(K=100.0, D=0.5, B_Q=0.02, dt=0.004, duration=2.0, tau=1.0)
    c, py = _closed_form_c_and_python(load_robot(name), cfg, tmp_path)
    np.testing.assert_allclose(c.force.numpy(), py.force.numpy(), atol=1e-10, rtol=0)  # K e: N-scale


@needs_cc
@pytest.mark.parametrize("mapping", [
    dict(mapping="transpose", K=30.0), dict(mapping="dls", D=0.5), dict(mapping="admittance", admittance=0.8, K=30.0),
])  # fmt: skip
def test_every_mapping_the_c_step_carries_gives_the_python_engines_trajectory(mapping, tmp_path):
    """J_inv^T, damped least squares and a numeric admittance (pkpmp.pmp.engine._pose_rate's non-exact branch),
    with and without actuator damping."""
    cfg = PMPConfig(**{"K": 100.0, "B_Q": 0.02, "dt": 0.004, "duration": 2.0, "tau": 1.0, **mapping})
    _closed_form_c_and_python(load_robot("stewart_sim"), cfg, tmp_path)


@needs_cc
@pytest.mark.parametrize("name", GENERIC)
def test_the_generic_c_loop_gives_the_python_engines_trajectory(name, tmp_path, monkeypatch):
    """Three Newton iterations per step in C against the Python engine on Pinocchio (warm-started Newton to
    SCHEMA_TOL): to 1e-9 at pkpmp's tolerance, to 1e-11 with Pinocchio solving to 1e-13 -- the difference is
    Python's stopping tolerance, the C solves to rounding."""
    from pkpmp.codegen import export_c, load_export
    from pkpmp.codegen.compiled import run_pmp_c
    from pkpmp.kinematics import PinocchioKinematics, pinocchio_backend

    robot = load_robot(name)
    cfg = PMPConfig(K=100.0, D=0.5, B_Q=0.02, dt=0.004, duration=2.0, tau=1.0)
    export_c(robot, cfg, tmp_path, without_limits=True)
    c = run_pmp_c(load_export(tmp_path, robot), _target(robot))
    for tol, atol in ((pinocchio_backend.SCHEMA_TOL, 1e-9), (1e-13, 1e-11)):
        monkeypatch.setattr(pinocchio_backend, "SCHEMA_TOL", tol)
        py = run_pmp(PinocchioKinematics(robot), pose0=torch.as_tensor(robot.home_pose), cfg=cfg,
                     target_pose=torch.as_tensor(_target(robot)))  # fmt: skip
        assert c.status == py.status == ("ok",)
        for field in ("pose", "q_a", "q_ref"):
            np.testing.assert_allclose(getattr(c, field).numpy(), getattr(py, field).numpy(), atol=atol, rtol=0)


@needs_cc
def test_a_pose_the_generic_c_cannot_assemble_gives_nan_as_pinocchio_does(tmp_path):
    from pkpmp.codegen import export_c, load_export
    from pkpmp.kinematics import PinocchioKinematics

    robot = load_robot("five_bar")
    export_c(robot, PMPConfig(), tmp_path, without_limits=True)
    export = load_export(tmp_path, robot)
    far = robot.home_pose + np.array([0.0, 1.0])  # a metre beyond the links' reach
    q, J, _ = export.kinematics(far)
    q_p, J_p = PinocchioKinematics(robot).pose_kernel()(far)
    assert np.isnan(q).all() and np.isnan(J).all() and np.isnan(q_p).all() and np.isnan(J_p).all()
    q, _, Z = export.kinematics(robot.home_pose)  # and home from home's warm start is home
    np.testing.assert_allclose(q, robot.home_q[robot.actuator_idx_q] + robot.actuator_offsets, atol=1e-15)


@needs_cc
@pytest.mark.parametrize("name, kind, blas", [
    ("stewart_sim", "pinn", None),
    pytest.param("stewart_sim", "pinn", "blasfeo", marks=pytest.mark.slow),
    pytest.param("delta_rotary", "ann", None, marks=pytest.mark.slow),
    pytest.param("sps6_prototype", "pinn", None, marks=pytest.mark.slow),
    ("stewart_sim", "legwise", None),
])  # fmt: skip
def test_a_learned_schema_in_c_gives_the_python_engines_trajectory(name, kind, blas, tmp_path):
    """The network's own layers and weights in C (float64 arithmetic on its float32 weights; J_inv by forward mode
    through the layers, in C) against the Python engine with the same model in float64 (J_inv by its own chain
    rule): a trained PINN, ANN or leg-wise schema, the transform layer's chain included; its products by CasADi's
    loops or BLASFEO."""
    from pkpmp.codegen import export_c, load_export
    from pkpmp.codegen.compiled import run_pmp_c
    from pkpmp.learn import RECIPES, build_model, train_schema

    robot = load_robot(name)
    recipe = RECIPES["quick"].with_overrides(n_samples=4000, epochs=3, batch_size=256)
    model = train_schema(robot, build_model(robot, kind), recipe, seed=0, progress=False).model.double()
    cfg = PMPConfig(K=100.0, B_Q=0.02, dt=0.004, duration=2.0, tau=1.0)
    export_c(robot, cfg, tmp_path, schema=model, blas=blas, without_limits=True)
    if blas:
        assert "-lblasfeo" in (tmp_path / "Makefile").read_text() and "blasfeo_blas_dgemm" in (
            tmp_path / "pkpmp_gen.c").read_text()  # fmt: skip
    c = run_pmp_c(load_export(tmp_path, robot), _target(robot))
    py = run_pmp(model, pose0=torch.as_tensor(robot.home_pose), cfg=cfg, target_pose=torch.as_tensor(_target(robot)))
    assert c.status == py.status and (c.valid_steps == py.valid_steps).all()  # a barely trained one may diverge
    # a diverging run multiplies rounding differences every period in its last steps: compared before them
    end = len(c.time) if c.status == ("ok",) else int(c.valid_steps[0]) - 30
    for field in ("pose", "q_a"):
        np.testing.assert_allclose(getattr(c, field)[:end].numpy(), getattr(py, field)[:end].numpy(), atol=1e-12,
                                   rtol=0)  # fmt: skip


@needs_cc
@pytest.mark.parametrize("name, target, atol", [
    ("stewart_sim", ["0.01", "0.02", "0.47", "3", "-2", "5"], 1e-12),
    ("five_bar", ["0.015", "-0.21"], 1e-9),  # the generic path: Python's Pinocchio schema stops at 1e-11 m
])  # fmt: skip
def test_the_example_program_prints_what_pkpmp_move_writes(name, target, atol, tmp_path):
    """pkpmp export c ROBOT, make, ./example TARGET: its %.17g trajectory against pkpmp move's trajectory.npz with
    the same target and gains (--no-limits: the export does not carry the limits)."""
    from pkpmp.cli import main

    gains = ["--K", "150", "--dt", "0.004", "--duration", "3", "--tau", "1"]
    assert main(["export", "c", name, *gains, "--no-limits", "--out", str(tmp_path / "gen")]) == 0
    if shutil.which("make"):
        subprocess.run(["make", "-s", "-C", str(tmp_path / "gen")], check=True, capture_output=True)
    else:
        from pkpmp.codegen import build_export

        build_export(tmp_path / "gen", "example")
    done = subprocess.run([str(tmp_path / "gen" / "example"), *target], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    rows = np.array([[float(v) for v in line.split()] for line in done.stdout.splitlines() if line[0] != "#"])
    assert main(["move", name, "--target-pose", *target, *gains, "--no-limits", "--out", str(tmp_path / "m")]) == 0
    z = np.load(tmp_path / "m" / "trajectory.npz")
    n_act = z["q_a"].shape[-1]
    np.testing.assert_allclose(rows[:, 0], z["time"], atol=1e-15, rtol=0)
    np.testing.assert_allclose(rows[:, 1 : 1 + n_act], z["q_a"][:, 0], atol=atol, rtol=0)
    np.testing.assert_allclose(rows[:, 1 + n_act :], z["pose"][:, 0], atol=atol, rtol=0)
    # and pkpmp move --backend c writes the same file
    assert main(["move", name, "--target-pose", *target, *gains, "--no-limits", "--backend", "c", "--out",
                 str(tmp_path / "c")]) == 0  # fmt: skip
    zc = np.load(tmp_path / "c" / "trajectory.npz")
    for key in ("pose", "q_a", "q_ref"):
        np.testing.assert_allclose(zc[key], z[key], atol=atol, rtol=0)
    assert list(zc["status"]) == list(z["status"]) == ["ok"]


@needs_cc
@pytest.mark.parametrize("K", [505.0, 900.0])  # at and past Euler's limit (500 at dt 4 ms): oscillating; stroke left
def test_the_c_guard_stops_where_the_python_one_does(K, tmp_path):
    from pkpmp.codegen import export_c, load_export
    from pkpmp.codegen.compiled import run_pmp_c

    robot = load_robot("stewart_sim")
    cfg = PMPConfig(K=K, dt=0.004, duration=2.0, tau=1.0, check_stability=False)
    export_c(robot, cfg, tmp_path, without_limits=True)
    c = run_pmp_c(load_export(tmp_path, robot), _target(robot))
    py = run_pmp(ClosedFormKinematics(robot), pose0=torch.as_tensor(robot.home_pose), cfg=cfg,
                 target_pose=torch.as_tensor(_target(robot)))  # fmt: skip
    assert (
        py.status[0].startswith("diverged: oscillating" if K < 600 else "diverged: actuator left")
        and c.status == py.status
    )
    assert (c.valid_steps == py.valid_steps).all() and py.valid_steps[0] < cfg.steps
    # an unstable step multiplies rounding differences every period: equal to 1e-12 while they are small
    np.testing.assert_allclose(c.q_a[:10].numpy(), py.q_a[:10].numpy(), atol=1e-12, rtol=0)


@needs_cc
def test_what_the_export_cannot_carry_is_refused_in_one_line(tmp_path, capsys):
    from pkpmp.cli import main
    from pkpmp.codegen import export_c, load_export

    with pytest.raises(ConfigError, match="newton_iterations must be at least 1, got 0"):
        export_c(load_robot("five_bar"), PMPConfig(), tmp_path / "a", newton_iterations=0, without_limits=True)
    for cfg, what in ((PMPConfig(admittance="metric"), "admittance 'metric'"),
                      (PMPConfig(reference="vtgs"), "reference 'vtgs'"),
                      (PMPConfig(time_base="terminal_attractor"), "time base 'terminal_attractor'")):  # fmt: skip
        with pytest.raises(ConfigError, match=f"does not carry {what}"):
            export_c(load_robot("stewart_sim"), cfg, tmp_path / "b", without_limits=True)
    limits = r"not carry stewart_sim's limits \(.*\d+ joint.*\) nor their fields.*--no-limits"
    with pytest.raises(ConfigError, match=limits):
        export_c(load_robot("stewart_sim"), PMPConfig(), tmp_path / "c")
    export_c(load_robot("stewart_sim"), PMPConfig(), tmp_path / "c", without_limits=True)
    with pytest.raises(InputFileError, match=r"made for stewart_sim \(geometry .*\); this is sps6_prototype"):
        load_export(tmp_path / "c", load_robot("sps6_prototype"))
    move = ["move", "stewart_sim", "--target-pose", "0", "0", "0.47", "0", "0", "0", "--backend", "c", "--out",
            str(tmp_path / "m")]  # fmt: skip
    assert main(move) == 2
    assert "use --no-limits --target-pose" in capsys.readouterr().err
    from pkpmp.learn import build_model

    with pytest.raises(ConfigError, match="the ann, pinn and legwise schemas; not ann_paper"):
        export_c(load_robot("stewart_sim"), PMPConfig(), tmp_path / "d",
                 schema=build_model(load_robot("stewart_sim"), "ann_paper"), without_limits=True)  # fmt: skip
    with pytest.raises(ConfigError, match="a BLAS serves a learned schema's matrix products; this export has none"):
        export_c(load_robot("stewart_sim"), PMPConfig(), tmp_path / "e", blas="blasfeo", without_limits=True)


def test_export_c_is_a_command():
    done = subprocess.run([sys.executable, "-m", "pkpmp.cli", "export", "c", "--help"], capture_output=True, text=True)
    assert done.returncode == 0 and "--build" in done.stdout and "--newton-iterations" in done.stdout
    from pkpmp.cli import _parser
    from pkpmp.codegen.export import NEWTON_ITERATIONS

    args = _parser().parse_args(["export", "c", "five_bar", "--out", "x"])
    assert args.newton_iterations == NEWTON_ITERATIONS


@needs_cc
@pytest.mark.parametrize("name, atol", [("stewart_sim", 1e-12), ("five_bar", 1e-9)])
def test_the_c_step_closes_the_loop_on_the_bus_as_python_does(name, atol, tmp_path):
    """run_compiled_on_bus (the export's pkpmp_loop_setpoint / pkpmp_loop_feedback each period) against
    run_pmp_on_bus (Python's engine, measured feedback) on the same fake CANopen drives, lockstep: the same set-points
    go out, the same (encoder-quantised) replies close the spring, the same trajectory."""
    from pkpmp.bus import FakeDrives, Streamer, run_pmp_on_bus
    from pkpmp.bus.closed_loop import run_compiled_on_bus
    from pkpmp.codegen import export_c, load_export
    from pkpmp.kinematics import geometric_schema

    robot = load_robot(name)
    schema = geometric_schema(robot)
    cfg = PMPConfig(K=50.0, duration=2.0, tau=1.0, dt=0.004)
    q_t = schema.q_a(torch.as_tensor(_target(robot))[None])[0]
    export_c(robot, cfg, tmp_path, without_limits=True)
    export = load_export(tmp_path, robot)
    runs = {}
    for backend in ("python", "c"):
        channel = f"codegen-{name}-{backend}"
        drives = FakeDrives(robot, channel=channel)
        streamer = Streamer(robot, channel=channel, drives=drives, check_limits=False)
        with drives, streamer:
            if backend == "python":
                runs[backend] = run_pmp_on_bus(schema, q_t, torch.as_tensor(robot.home_pose), cfg, streamer)
            else:
                runs[backend] = run_compiled_on_bus(export, q_t.numpy(), streamer)
    (py, py_log), (c, c_log) = runs["python"], runs["c"]
    assert py.status == c.status == ("ok",) and py_log.counts() == c_log.counts()
    assert c_log.counts()["acked"] == cfg.steps * robot.n_act
    np.testing.assert_allclose(c_log.commanded, py_log.commanded, atol=atol, rtol=0)
    for field in ("pose", "q_a", "q_ref", "force"):
        np.testing.assert_allclose(getattr(c, field).numpy(), getattr(py, field).numpy(), atol=atol, rtol=0)
    # the loop in C needs the limits off: the export does not carry them
    drives = FakeDrives(robot, channel=f"codegen-{name}-limits")
    streamer = Streamer(robot, channel=f"codegen-{name}-limits", drives=drives)
    with drives, streamer, pytest.raises(ConfigError, match="does not carry the robot's limits.*check_limits=False"):
        run_compiled_on_bus(export, q_t.numpy(), streamer)


@needs_cc
@pytest.mark.slow  # trains pkpmp demo's PINN on a clean machine (the schema cache keeps it afterwards)
def test_a_pinn_checkpoint_exported_prints_what_pkpmp_move_writes(tmp_path):
    """The done-when for a learned schema: pkpmp export c --schema CKPT (the paper-size PINN, demo recipe, seed 0),
    make, ./example: its trajectory equals pkpmp move --schema CKPT --backend c's NPZ and the Python engine with the
    same network in float64 to 1e-12; pkpmp move --schema CKPT runs the network in float32, which moves the
    trajectory by that rounding only."""
    from pkpmp.cli import main
    from pkpmp.learn import load_schema
    from pkpmp.learn.cache import cached_schema

    robot = load_robot("stewart_sim")
    _, checkpoint, _ = cached_schema(robot, "pinn", "demo", seed=0, progress=False)
    target = ["0.01", "0.02", "0.47", "3", "-2", "5"]
    gains = ["--K", "150", "--dt", "0.004", "--duration", "3", "--tau", "1", "--schema", str(checkpoint)]
    assert main(["export", "c", "stewart_sim", *gains, "--no-limits", "--out", str(tmp_path / "gen"), "--build"]) == 0
    done = subprocess.run([str(tmp_path / "gen" / "example"), *target], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    rows = np.array([[float(v) for v in line.split()] for line in done.stdout.splitlines() if line[0] != "#"])
    move = ["move", "stewart_sim", "--target-pose", *target, *gains, "--no-limits", "--out"]
    assert main([*move, str(tmp_path / "c"), "--backend", "c"]) == 0
    assert main([*move, str(tmp_path / "py")]) == 0
    zc, zp = np.load(tmp_path / "c" / "trajectory.npz"), np.load(tmp_path / "py" / "trajectory.npz")
    np.testing.assert_allclose(rows[:, 1:7], zc["q_a"][:, 0], atol=1e-12, rtol=0)
    np.testing.assert_allclose(rows[:, 7:], zc["pose"][:, 0], atol=1e-12, rtol=0)
    T = torch.tensor([float(v) for v in target], dtype=torch.float64)
    T[3:] = torch.deg2rad(T[3:])
    cfg = PMPConfig(K=150.0, B_Q=0.02, dt=0.004, duration=3.0, tau=1.0)  # pkpmp move's B_Q
    py64 = run_pmp(load_schema(checkpoint, robot).double(), pose0=torch.as_tensor(robot.home_pose), cfg=cfg,
                   target_pose=T)  # fmt: skip
    np.testing.assert_allclose(rows[:, 7:], py64.pose[:, 0].numpy(), atol=1e-12, rtol=0)
    assert list(zc["status"]) == list(zp["status"]) == ["ok"]
    assert 0 < np.abs(zc["pose"] - zp["pose"]).max() < 1e-5  # float32 rounding of the network, nothing more


@needs_cc
@pytest.mark.slow  # an 8-unknown generic export: several seconds of gcc
def test_a_stacked_task_exports_too(tmp_path):
    """Four five-bar legs as one robot with a stacked task (8 actuators, 4 feet x z): the generic path's square system
    stacks every output's coordinates, as the Pinocchio path does."""
    import probes

    from pkpmp.codegen import export_c, load_export
    from pkpmp.codegen.compiled import run_pmp_c
    from pkpmp.kinematics import PinocchioKinematics

    urdf, yaml = probes.quadruped_urdf()
    (tmp_path / "quadruped.yaml").write_text(yaml)
    (tmp_path / "quadruped.urdf").write_text(urdf)
    robot = load_robot(tmp_path / "quadruped.urdf", home=probes.quadruped_home())
    cfg = PMPConfig(K=100.0, B_Q=0.02, dt=0.004, duration=1.0, tau=0.5)
    export_c(robot, cfg, tmp_path / "gen", without_limits=True)
    c = run_pmp_c(load_export(tmp_path / "gen", robot), _target(robot))
    py = run_pmp(PinocchioKinematics(robot), pose0=torch.as_tensor(robot.home_pose), cfg=cfg,
                 target_pose=torch.as_tensor(_target(robot)))  # fmt: skip
    assert c.status == py.status == ("ok",)
    for field in ("pose", "q_a"):
        np.testing.assert_allclose(getattr(c, field).numpy(), getattr(py, field).numpy(), atol=1e-9, rtol=0)
