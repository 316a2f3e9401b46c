"""MuJoCo: every robot pkpmp loads exported as a MuJoCo model, checked with MuJoCo itself (its own XML loader,
its own stepping) against pkpmp's forward kinematics (closed form or Pinocchio), and MuJoCo as a fourth solver."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest
import torch
from conftest import GEPETTO, needs_external

from pkpmp.cli import main
from pkpmp.kinematics import PinocchioKinematics
from pkpmp.kinematics.geometric import geometric_schema
from pkpmp.kinematics.sampling import sample_workspace
from pkpmp.mechanism.coordinates import pose_vector
from pkpmp.robot.loader import load_robot
from pkpmp.sim import MujocoSolver, export_mjcf

COORDS = ("x", "y", "z", "roll", "pitch", "yaw")


def _site_pose(model, data, out: str, ref: str, coordinates) -> np.ndarray:
    o, r = model.site(out).id, model.site(ref).id
    Mo = pin.SE3(data.site_xmat[o].reshape(3, 3).copy(), data.site_xpos[o].copy())
    Mr = pin.SE3(data.site_xmat[r].reshape(3, 3).copy(), data.site_xpos[r].copy())
    return pose_vector(Mr.inverse() * Mo)[[COORDS.index(c) for c in coordinates]]


def test_the_exported_stewart_platform_settles_on_the_commanded_pose_in_plain_mujoco(tmp_path, capsys):
    """The issue's check, with MuJoCo's own file loader and mj_step: gravity off, ctrl = the closed form's leg
    lengths of a pose, 3 s: the output site within 1 um (and 1 urad) of that pose."""
    robot = load_robot("stewart_sim")
    path = tmp_path / "s.xml"
    assert main(["export", "mjcf", "stewart_sim", "--out", str(path)]) == 0
    assert "wrote" in capsys.readouterr().out
    model = mujoco.MjModel.from_xml_path(str(path))
    model.opt.gravity[:] = 0.0
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    ids = [model.actuator(f"servo_{a.joint}").id for a in robot.actuators]
    assert np.abs(data.actuator_length[ids] + robot.actuator_offsets - robot.home_q_a).max() < 1e-12  # qpos0 is home
    target = robot.home_pose + np.array([0.01, -0.015, 0.02, 0.05, -0.04, 0.06])
    data.ctrl[:] = geometric_schema(robot).q_a(torch.as_tensor(target)[None])[0].numpy()
    for _ in range(int(3.0 / model.opt.timestep)):
        mujoco.mj_step(model, data)
    got = _site_pose(model, data, "site_platform", "site_base", robot.task.coordinates)
    assert np.abs(got - target).max() < 1e-6
    assert main(["export", "mjcf", "stewart_sim", "--out", str(path)]) == 0  # pkpmp's own file: replaced
    mine = tmp_path / "mine.xml"
    mine.write_text("<mujoco/>")
    assert main(["export", "mjcf", "stewart_sim", "--out", str(mine)]) == 2 and mine.read_text() == "<mujoco/>"


@pytest.mark.parametrize("name", ["stewart_sim", "five_bar_3d", "delta_rotary"])
def test_the_export_is_the_same_mechanism_joint_for_joint(name):
    """Pinocchio's assembled configuration at a seeded pose, written into MuJoCo's qpos joint by joint: every
    equality constraint is satisfied and every servo's length plus offset is pkpmp's q_a there."""
    robot = load_robot(name)
    export = export_mjcf(robot, gravity=False)
    model = mujoco.MjModel.from_xml_string(export.text)
    data = mujoco.MjData(model)
    poses = sample_workspace(robot, 4, seed=3)
    asm = PinocchioKinematics(robot).assemble(poses)
    m = robot.model
    for q, q_a in zip(asm.q, asm.q_a):
        for i in range(model.njnt):
            joint = m.joints[m.getJointId(model.joint(i).name)]
            adr = model.jnt_qposadr[i]
            assert int(model.jnt_type[i]) in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
            data.qpos[adr] = np.arctan2(q[joint.idx_q + 1], q[joint.idx_q]) if joint.nq == 2 else q[joint.idx_q]
        mujoco.mj_forward(model, data)
        assert np.abs(data.efc_pos[: data.ne]).max() < 1e-12
        ids = [model.actuator(n).id for n in export.actuators]
        assert np.abs(data.actuator_length[ids] + robot.actuator_offsets - q_a).max() < 1e-12


@pytest.mark.parametrize(
    "name",
    [
        "stewart_sim",
        "five_bar",
        pytest.param("sps6_prototype", marks=pytest.mark.slow),
        pytest.param("delta_kr3_legs", marks=pytest.mark.slow),
        pytest.param("delta_rotary", marks=pytest.mark.slow),
        pytest.param("five_bar_3d", marks=pytest.mark.slow),
        pytest.param("robot_delta", marks=pytest.mark.slow),
        pytest.param("cad_hexapod", marks=pytest.mark.slow),
        pytest.param("serial_parallel_leg", marks=pytest.mark.slow),
    ],
)
def test_mujoco_as_the_fourth_solver_agrees_within_a_micrometre(name):
    """Every bundled robot and example: MuJoCo's settled output pose (gravity off, servos holding the geometric
    schema's q_a) within 1 um / 1 urad of the pose."""
    robot = load_robot(name)
    solver = MujocoSolver(robot)
    poses = sample_workspace(robot, 3, seed=1)
    q_a = geometric_schema(robot).q_a(torch.as_tensor(poses)).numpy()
    for T, q in zip(poses, q_a):
        res = solver.solve(q)
        assert res.settled and np.abs(res.pose - T).max() < 1e-6, (T, res)


@needs_external
@pytest.mark.slow
@pytest.mark.parametrize("name", ["robot_delta", "cassie_like", "wl16_like"])
def test_imported_gepetto_robots_export_and_agree(name):
    robot = load_robot(GEPETTO / name / "robot.urdf")
    solver = MujocoSolver(robot)
    poses = sample_workspace(robot, 2, seed=1)
    for T, q in zip(poses, geometric_schema(robot).q_a(torch.as_tensor(poses)).numpy()):
        res = solver.solve(q)
        assert res.settled and np.abs(res.pose - T).max() < 1e-6


def test_cad_ball_joints_export_as_ball_joints_and_the_notes_say_what_was_assumed():
    """The serial-parallel leg's rods end in three revolutes on massless links (a CAD ball joint): one MuJoCo
    ball each; bodies without inertia get the stated default, and the export says so."""
    robot = load_robot("serial_parallel_leg")
    export = export_mjcf(robot)
    model = mujoco.MjModel.from_xml_string(export.text)
    balls = [
        model.joint(i).name for i in range(model.njnt) if int(model.jnt_type[i]) == int(mujoco.mjtJoint.mjJNT_BALL)
    ]
    assert balls == ["ankle_rod_ball_rz", "knee_rod_ball_rz"]
    assert any("exported as one ball joint" in n for n in export.notes)
    assert any("19 moving bodies" in n and "0.1 kg each" in n for n in export_mjcf(load_robot("stewart_sim")).notes)
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST and model.opt.gravity[2] == -9.81


def test_check_with_the_mujoco_plant(capsys):
    assert main(["check", "five_bar", "--poses", "3", "--plant", "mujoco"]) == 0
    out = capsys.readouterr().out
    assert "mujoco     settled output pose vs pkpmp's forward kinematics at 3 workspace poses" in out
    assert "agrees" in out
