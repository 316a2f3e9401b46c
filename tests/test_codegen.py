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
from pkpmp.errors import ConfigError, InputFileError, KinematicsError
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
    f = kinematics_function(robot)
    T = sample_workspace(robot, 20, seed=4)
    q, J = ClosedFormKinematics(robot).q_a_and_J_inv(torch.as_tensor(T))
    for i, t in enumerate(T):
        q_c, J_c = (np.array(x) for x in f(t))
        np.testing.assert_allclose(q_c.ravel(), q[i].numpy(), atol=1e-12, rtol=0)
        np.testing.assert_allclose(J_c, J[i].numpy(), atol=1e-12, rtol=0)


def _target(robot, seed: int = 3) -> np.ndarray:
    return sample_workspace(robot, 1, seed=seed)[0]


@needs_cc
@pytest.mark.parametrize("name", CLOSED_FORM)
def test_the_c_loop_gives_the_python_engines_trajectory(name, tmp_path):
    from pkpmp.codegen import export_c, load_export
    from pkpmp.codegen.compiled import run_pmp_c

    robot = load_robot(name)
    cfg = PMPConfig(K=100.0, D=0.5, B_Q=0.02, dt=0.004, duration=2.0, tau=1.0)
    export_c(robot, cfg, tmp_path)
    c = run_pmp_c(load_export(tmp_path, robot), _target(robot))
    py = run_pmp(ClosedFormKinematics(robot), pose0=torch.as_tensor(robot.home_pose), cfg=cfg,
                 target_pose=torch.as_tensor(_target(robot)))  # fmt: skip
    assert c.status == py.status == ("ok",)
    for field in ("pose", "q_a", "q_ref"):
        np.testing.assert_allclose(getattr(c, field).numpy(), getattr(py, field).numpy(), atol=1e-12, rtol=0)
    np.testing.assert_allclose(c.force.numpy(), py.force.numpy(), atol=1e-10, rtol=0)  # K e: N-scale


@needs_cc
@pytest.mark.parametrize("name, kind", [
    ("stewart_sim", "pinn"),
    pytest.param("delta_rotary", "ann", marks=pytest.mark.slow),
    pytest.param("sps6_prototype", "pinn", marks=pytest.mark.slow),
])  # fmt: skip
def test_a_learned_schema_in_c_gives_the_python_engines_trajectory(name, kind, tmp_path):
    """The network's own layers and weights in C (float64 arithmetic on its float32 weights) against the Python
    engine with the same model in float64: a trained PINN or ANN, its transform layer's chain included."""
    from pkpmp.codegen import export_c, load_export
    from pkpmp.codegen.compiled import run_pmp_c
    from pkpmp.learn import RECIPES, build_model, train_schema

    robot = load_robot(name)
    recipe = RECIPES["quick"].with_overrides(n_samples=4000, epochs=3, batch_size=256)
    model = train_schema(robot, build_model(robot, kind), recipe, seed=0, progress=False).model.double()
    cfg = PMPConfig(K=100.0, B_Q=0.02, dt=0.004, duration=2.0, tau=1.0)
    export_c(robot, cfg, tmp_path, schema=model)
    c = run_pmp_c(load_export(tmp_path, robot), _target(robot))
    py = run_pmp(model, pose0=torch.as_tensor(robot.home_pose), cfg=cfg, target_pose=torch.as_tensor(_target(robot)))
    assert c.status == py.status and (c.valid_steps == py.valid_steps).all()  # a barely trained one may diverge
    # a diverging run multiplies rounding differences every period in its last steps: compared before them
    end = len(c.time) if c.status == ("ok",) else int(c.valid_steps[0]) - 30
    for field in ("pose", "q_a"):
        np.testing.assert_allclose(getattr(c, field)[:end].numpy(), getattr(py, field)[:end].numpy(), atol=1e-12,
                                   rtol=0)  # fmt: skip


@needs_cc
def test_the_example_program_prints_what_pkpmp_move_writes(tmp_path):
    """pkpmp export c stewart_sim, make, ./example X Y Z R P Y: its %.17g trajectory against pkpmp move's
    trajectory.npz with the same target and gains (--no-limits: the export does not carry the limits)."""
    from pkpmp.cli import main

    target = ["0.01", "0.02", "0.47", "3", "-2", "5"]
    gains = ["--K", "150", "--dt", "0.004", "--duration", "3", "--tau", "1"]
    assert main(["export", "c", "stewart_sim", *gains, "--out", str(tmp_path / "gen")]) == 0
    if shutil.which("make"):
        subprocess.run(["make", "-s", "-C", str(tmp_path / "gen")], check=True, capture_output=True)
    else:
        from pkpmp.codegen import build_export

        build_export(tmp_path / "gen", "example")
    done = subprocess.run([str(tmp_path / "gen" / "example"), *target], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    rows = np.array([[float(v) for v in line.split()] for line in done.stdout.splitlines() if line[0] != "#"])
    assert main(["move", "stewart_sim", "--target-pose", *target, *gains, "--no-limits", "--out",
                 str(tmp_path / "m")]) == 0  # fmt: skip
    z = np.load(tmp_path / "m" / "trajectory.npz")
    np.testing.assert_allclose(rows[:, 0], z["time"], atol=1e-15, rtol=0)
    np.testing.assert_allclose(rows[:, 1:7], z["q_a"][:, 0], atol=1e-12, rtol=0)
    np.testing.assert_allclose(rows[:, 7:], z["pose"][:, 0], atol=1e-12, rtol=0)
    # and pkpmp move --backend c writes the same file
    assert main(["move", "stewart_sim", "--target-pose", *target, *gains, "--no-limits", "--backend", "c", "--out",
                 str(tmp_path / "c")]) == 0  # fmt: skip
    zc = np.load(tmp_path / "c" / "trajectory.npz")
    for key in ("pose", "q_a", "q_ref"):
        np.testing.assert_allclose(zc[key], z[key], atol=1e-12, rtol=0)
    assert list(zc["status"]) == list(z["status"]) == ["ok"]


@needs_cc
@pytest.mark.parametrize("K", [505.0, 900.0])  # at and past Euler's limit (500 at dt 4 ms): oscillating; stroke left
def test_the_c_guard_stops_where_the_python_one_does(K, tmp_path):
    from pkpmp.codegen import export_c, load_export
    from pkpmp.codegen.compiled import run_pmp_c

    robot = load_robot("stewart_sim")
    cfg = PMPConfig(K=K, dt=0.004, duration=2.0, tau=1.0, check_stability=False)
    export_c(robot, cfg, tmp_path)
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

    with pytest.raises(KinematicsError, match="no closed form for five_bar.*Newton iterations are not exported yet"):
        export_c(load_robot("five_bar"), PMPConfig(), tmp_path / "a")
    with pytest.raises(ConfigError, match="does not carry mapping 'transpose'"):
        export_c(load_robot("stewart_sim"), PMPConfig(mapping="transpose"), tmp_path / "b")
    export_c(load_robot("stewart_sim"), PMPConfig(), tmp_path / "c")
    with pytest.raises(InputFileError, match=r"made for stewart_sim \(geometry .*\); this is sps6_prototype"):
        load_export(tmp_path / "c", load_robot("sps6_prototype"))
    move = ["move", "stewart_sim", "--target-pose", "0", "0", "0.47", "0", "0", "0", "--backend", "c", "--out",
            str(tmp_path / "m")]  # fmt: skip
    assert main(move) == 2
    assert "use --no-limits --target-pose" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="carries the closed form and the ann and pinn schemas; not legwise"):
        from pkpmp.learn import build_model

        export_c(
            load_robot("stewart_sim"),
            PMPConfig(),
            tmp_path / "d",
            schema=build_model(load_robot("stewart_sim"), "legwise"),
        )


def test_export_c_is_a_command():
    done = subprocess.run([sys.executable, "-m", "pkpmp.cli", "export", "c", "--help"], capture_output=True, text=True)
    assert done.returncode == 0 and "--build" in done.stdout
