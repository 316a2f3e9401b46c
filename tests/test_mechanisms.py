"""Any closed-loop mechanism, end to end, on the example mechanisms (``urdf/examples``, one of each kind a
description brings: :mod:`pkpmp.robot.examples`): each loads, its kinematics agree three ways (Pinocchio's
implicit function theorem, central differences of its assembly, CasADi FK), PMP moves it to a target that
FK confirms, and a learned schema trains on it."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch

import pkpmp
from pkpmp import PMPConfig, run_pmp
from pkpmp.errors import RobotDescriptionError
from pkpmp.kinematics import PinocchioKinematics, geometric_schema, solve_fk
from pkpmp.kinematics.crosscheck import central_difference_jacobian, cross_check
from pkpmp.learn.transform import output_points
from pkpmp.robot import parse_robot
from pkpmp.robot.loader import example_names

EXAMPLES = ("robot_delta", "five_bar", "five_bar_3d", "cad_hexapod", "serial_parallel_leg")
#: what each is, as counted at home: (task coordinates, actuators, idle DoF)
COUNTS = {
    "robot_delta": (("y", "z"), 2, 0),
    "five_bar": (("y", "z"), 2, 0),
    "five_bar_3d": (("x", "z"), 2, 0),
    "cad_hexapod": (("x", "y", "z", "roll", "pitch", "yaw"), 6, 6),  # six legs spinning about their axes
    "serial_parallel_leg": (("x", "y", "z", "pitch", "yaw"), 5, 2),  # two rods spinning
}
_ROBOTS: dict[str, pkpmp.Robot] = {}


def _robot(name: str) -> pkpmp.Robot:
    if name not in _ROBOTS:
        _ROBOTS[name] = pkpmp.load_robot(name)
    return _ROBOTS[name]


def test_the_corpus_ships_with_the_package():
    assert set(EXAMPLES) <= set(example_names())


@pytest.mark.parametrize("name", EXAMPLES)
@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_loads_with_inferred_home_workspace_and_mobility(name):
    robot = _robot(name)
    coords, n_act, idle = COUNTS[name]
    assert robot.pose_names == coords and robot.n_act == n_act and robot.mobility.idle == idle
    assert robot.legs == () and "home" in robot.inferred
    assert ("workspace" in robot.inferred) == (name != "cad_hexapod")  # the hexapod's block gives it
    assert (robot.workspace_lower < robot.home_pose).all() and (robot.home_pose < robot.workspace_upper).all()
    # home is assembled, inside the strokes
    mech = robot.build_mechanism()
    mech.update(robot.home_q)
    assert np.abs(mech.closure_residual(jacobian=False)[0]).max() < 1e-9
    assert (robot.stroke_lower <= robot.home_q_a).all() and (robot.home_q_a <= robot.stroke_upper).all()


@pytest.mark.parametrize("name", EXAMPLES)
def test_generic_path_agrees_with_differences_and_casadi_fk(name):
    robot = _robot(name)
    rep = cross_check(robot, n_poses=25, seed=3)
    assert rep.agrees, "\n".join(rep.lines(robot))
    assert rep.fk_ok == 25 and rep.J_constraints_vs_differences < 1e-6 * max(1.0, rep.J_scale)


@pytest.mark.parametrize("name", EXAMPLES)
def test_the_body_schema_is_the_assembly_and_its_derivative(name):
    """q_a(T) and J_inv(T) of the Pinocchio schema (warm-started, batched) against a cold assembly and
    central differences of it, and against CasADi FK: FK(q_a(T)) = T."""
    robot = _robot(name)
    pk = PinocchioKinematics(robot)
    T = pkpmp.sample_workspace(robot, 12, seed=5)
    q_a, J = (x.numpy() for x in pk.q_a_and_J_inv(torch.as_tensor(T)))
    cold = PinocchioKinematics(robot).assemble(T)
    assert cold.converged.all()
    np.testing.assert_allclose(q_a, cold.q_a, atol=1e-9, rtol=0)
    J_fd = central_difference_jacobian(lambda x: PinocchioKinematics(robot).assemble(x, q_seed=cold.q).q_a, T)
    np.testing.assert_allclose(J, J_fd, atol=1e-6 * max(1.0, np.abs(J).max()), rtol=0)
    fk = solve_fk(robot, q_a)
    assert fk.ok.all()
    np.testing.assert_allclose(fk.pose, T, atol=1e-9, rtol=0)


@pytest.mark.parametrize("name", EXAMPLES)
def test_pmp_moves_it_to_a_target_that_fk_confirms(name):
    robot = _robot(name)
    schema = PinocchioKinematics(robot)  # the generic path drives PMP on every mechanism
    assert isinstance(schema, pkpmp.BodySchema) and isinstance(geometric_schema(robot), pkpmp.BodySchema)
    target = robot.home_pose + 0.6 * (robot.workspace_upper - robot.home_pose)
    q_t = schema.q_a(torch.as_tensor(target))
    res = run_pmp(schema, q_t, torch.as_tensor(robot.home_pose), PMPConfig(K=60.0, duration=2.0, B_Q=0.02))
    assert res.status == ("ok",)
    np.testing.assert_allclose(res.q_a[-1, 0].numpy(), q_t.numpy(), atol=1e-9, rtol=0)
    np.testing.assert_allclose(res.final_pose[0].numpy(), target, atol=1e-8, rtol=0)
    fk = pkpmp.fk_cross_check(robot, res)
    assert fk.fk_ok.all() and fk.same_mode.all() and fk.position_disagreement[0] < 1e-8


@pytest.mark.slow
@pytest.mark.parametrize("name", EXAMPLES)
@pytest.mark.parametrize("kind", ["ann", "pinn"])
def test_a_learned_schema_trains_on_labels_from_the_generic_path(name, kind):
    robot = _robot(name)
    recipe = pkpmp.learn.RECIPES["quick"].with_overrides(n_samples=3000, epochs=6)
    res = pkpmp.train_schema(robot, pkpmp.build_model(robot, kind), recipe, progress=False)
    span = float((robot.stroke_upper - robot.stroke_lower).max())
    assert res.J_rel_error is not None and np.isfinite(res.val_rmse) and res.val_rmse < 0.1 * span
    assert res.history[-1, 2] < res.history[0, 2]  # it learns
    target = robot.home_pose + 0.3 * (robot.workspace_upper - robot.home_pose)
    run = run_pmp(res.model, res.model.q_a(torch.as_tensor(target)), torch.as_tensor(robot.home_pose),
                  PMPConfig(K=50.0, duration=1.0))  # fmt: skip
    assert run.status == ("ok",) and torch.isfinite(run.pose).all()


def test_the_pinn_transform_layer_places_the_output_points_where_pinocchio_does():
    """cad_hexapod's task is the platform's full pose, so the layer is exact: the points it places from the
    task pose are where Pinocchio's assembly puts those frames and joint origins."""
    import pinocchio as pin

    from pkpmp.learn.transform import TransformLayer

    robot = _robot("cad_hexapod")
    names, _ = output_points(robot)
    T = pkpmp.sample_workspace(robot, 6, seed=2)
    P = TransformLayer(robot)(torch.as_tensor(T)).numpy()
    asm = PinocchioKinematics(robot).assemble(T)
    m, d = robot.model, robot.model.createData()
    assert any(n.startswith("joint ") for n in names) and not all(n.startswith("joint ") for n in names)
    for k in range(len(T)):
        pin.framesForwardKinematics(m, d, asm.q[k])
        for i, n in enumerate(names):  # closure frames, and joint origins where a ball meets the platform
            if n.startswith("joint "):
                j = m.getJointId(n.removeprefix("joint "))
                where = (d.oMi[m.parents[j]] * m.jointPlacements[j]).translation
            else:
                where = d.oMf[m.getFrameId(n)].translation
            np.testing.assert_allclose(P[k, i], where, atol=1e-7)


def test_bad_mechanisms_are_refused_with_what_is_free():
    import re

    text = _robot("five_bar").urdf_xml
    mot2 = re.search(r'\s*<actuator joint="mot2"[^>]*/>', text).group(0)
    cases = [
        (text.replace('coordinates="y z"', 'coordinates="x z"'), r"task coordinate\(s\) \['x'\] cannot move"),
        (text.replace(mot2, ""), r"1 actuators for 2 task coordinates \['y', 'z'\]"),
        (
            text.replace('coordinates="y z"', 'coordinates="y"'),
            r"actuator\(s\) \['mot1', 'mot2'\] can move while the task",
        ),
        # the passive crank of the first arm's parallelogram actuated instead of the second motor: it only
        # follows the first motor, so the second arm's DoF is left free
        (
            _robot("robot_delta").urdf_xml.replace('joint="mot2"', 'joint="pivot1"'),
            r"the actuators do not determine the task: .* along joints",
        ),
        (text.replace('type="6d"', 'type="7d"'), r"type '7d' is not supported; give type=\"3d\""),
        (text.replace('frame_b="tip2"', 'frame_b="nope"'), r"closure 'loop1' frame_b: unknown frame 'nope'"),
        (text.replace('coordinates="y z"', 'coordinates="z y"'), r"must be in the order \['y', 'z'\]"),
    ]
    for variant, match in cases:
        with pytest.raises(RobotDescriptionError, match=match):
            parse_robot(variant)


@pytest.mark.slow
def test_every_command_works_on_a_general_mechanism(tmp_path, capsys):
    from pkpmp.cli import main

    def run(*args):
        rc = main([str(a) for a in args])
        return rc, capsys.readouterr()

    rc, out = run("check", "five_bar", "--poses", "10")
    assert rc == 0 and "task       [y z] of frame 'effector'" in out.out and "inferred   workspace" in out.out
    rc, out = run("move", "five_bar", "--target-pose", "0.01", "-0.21", "--out", tmp_path / "mv", "--bus")
    assert rc == 0 and "status ok" in out.out and "same mode True" in out.out and "lost 0" in out.out
    rc, out = run("stream", "five_bar", tmp_path / "mv" / "trajectory.npz")
    assert rc == 0 and "lost 0, not sent 0" in out.out
    rc, out = run("train", "five_bar", "--model", "pinn", "--recipe", "quick", "--samples", "400", "--epochs", "1",
                  "--out", tmp_path / "p.pt")  # fmt: skip
    assert rc == 0 and "trained pinn" in out.out
    rc, out = run("evaluate", "five_bar", tmp_path / "p.pt", "--poses", "40")
    assert rc == 0 and "in workspace" in out.out and "outside (+20%)" in out.out
    rc, out = run("train", "five_bar", "--model", "legwise", "--recipe", "quick", "--out", tmp_path / "l.pt")
    assert rc == 2 and "the leg-wise schema needs legs" in out.err


@pytest.mark.slow
def test_the_demo_runs_on_a_general_mechanism(tmp_path, monkeypatch):
    from pkpmp.demo import run_demo
    from pkpmp.learn import RECIPES

    monkeypatch.setenv("PKPMP_CACHE", str(tmp_path / "cache"))
    lines = []
    out = run_demo("five_bar", out=tmp_path / "demo", recipe=RECIPES["quick"].with_overrides(n_samples=2000, epochs=2),
                   print_fn=lines.append)  # fmt: skip
    text = "\n".join(lines)
    assert text.count("analytic  ") == 5 and (out / "robot_3d.png").is_file() and (out / "report.md").is_file()


def test_cad_closed_form_is_detected_on_the_cad_hexapod_as_it_is():
    """cad_hexapod's joint origins sit anywhere along their axes and its sliders point tip -> pivot: the
    closed form is detected with a geometric tolerance and equals the Pinocchio path."""
    from pkpmp.kinematics import ClosedFormKinematics

    robot = _robot("cad_hexapod")
    cf = geometric_schema(robot)
    assert isinstance(cf, ClosedFormKinematics) and all(g.length_sign == -1 for g in cf.geometry)
    T = torch.as_tensor(pkpmp.sample_workspace(robot, 50, seed=4))
    q_c, J_c = cf.q_a_and_J_inv(T)
    q_p, J_p = PinocchioKinematics(robot).q_a_and_J_inv(T)
    torch.testing.assert_close(q_c, q_p, atol=1e-10, rtol=0)  # the Pinocchio schema solves to 1e-11 m (SCHEMA_TOL)
    torch.testing.assert_close(J_c, J_p, atol=1e-9, rtol=0)


def test_a_leg_off_the_closed_form_falls_back_to_pinocchio_and_says_why():
    import re

    from pkpmp.errors import KinematicsError
    from pkpmp.kinematics import ClosedFormKinematics

    text = _robot("cad_hexapod").urdf_xml
    # leg 4's slider tilted by 1 mrad: its line no longer passes through the two ball joints' centres
    joint = re.search(r'<joint name="leg4_slider".*?</joint>', text, flags=re.S).group(0)
    axis = re.search(r'<axis xyz="([^"]*)"', joint).group(1)
    tilted = np.array([float(v) for v in axis.split()]) + [1e-3, 0.0, 0.0]
    tilted = " ".join(repr(float(v)) for v in tilted / np.linalg.norm(tilted))
    text = text.replace(joint, joint.replace(f'<axis xyz="{axis}"', f'<axis xyz="{tilted}"'))
    robot = parse_robot(text)  # it still loads: the Pinocchio path needs no closed form
    with pytest.raises(KinematicsError, match=r"the slider's line passes [\d.]+ um from the pivots \(tolerance"):
        ClosedFormKinematics(robot)
    assert isinstance(geometric_schema(robot), PinocchioKinematics)


def _with_third_motor() -> pkpmp.Robot:
    text = _robot("five_bar").urdf_xml
    return parse_robot(text.replace("  </pkpmp>", '    <actuator joint="elbow1" min="-3" max="3"/>\n  </pkpmp>'))


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_redundant_actuation_drives_pmp_with_a_rectangular_J_inv():
    robot = _with_third_motor()  # three motors for two task coordinates
    assert robot.n_act == 3 and robot.n_pose == 2 and robot.mobility.actuated == 3
    assert any("'elbow1'>: an actuator; its stroke limits it" in n for n in robot.limits.notes)  # its block range
    pk = PinocchioKinematics(robot)
    target = robot.home_pose + 0.005
    assert pk.J_inv(torch.as_tensor(target)).shape == (3, 2)
    for cfg in (PMPConfig(duration=2.0), PMPConfig(duration=2.0, mapping="dls")):
        for batch in (1, 2):  # the one-robot loop and the batched loop
            res = run_pmp(pk, target_pose=torch.as_tensor(target).expand(batch, 2), cfg=cfg)
            assert all(s == "ok" for s in res.status)
            np.testing.assert_allclose(res.final_pose[:, :].numpy(), np.broadcast_to(target, (batch, 2)), atol=1e-9)
    assert pkpmp.compute_metrics(res).final_mad.max() < 1e-9 and pkpmp.fk_cross_check(res).fk_ok.all()
    assert cross_check(robot, n_poses=10, seed=1).agrees


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_the_api_speaks_poses_and_results_know_their_robot():
    robot = _robot("five_bar")
    res = run_pmp(PinocchioKinematics(robot), target_pose=robot.home_pose + 0.004, cfg=PMPConfig(duration=2.0))
    assert res.status == ("ok",) and torch.equal(res.pose[0, 0], torch.as_tensor(robot.home_pose))  # starts at home
    assert pkpmp.compute_metrics(res).final_mad[0] < 1e-9
    assert pkpmp.fk_cross_check(res).position_disagreement[0] < 1e-8
    assert pkpmp.stream_result(res).counts()["lost"] == 0
    with pytest.raises(pkpmp.ConfigError, match="give exactly one of q_target"):
        run_pmp(PinocchioKinematics(robot))
    with pytest.raises(pkpmp.LimitError, match="cannot be assembled"):
        run_pmp(PinocchioKinematics(robot), target_pose=robot.home_pose + 10.0)


def test_mimic_joints_are_honoured_not_loaded_as_independent_joints():
    text = _robot("five_bar").urdf_xml
    antenna = (
        '<link name="antenna1"/><link name="antenna2"/>'
        '<joint name="antenna_a" type="revolute"><parent link="base"/><child link="antenna1"/><axis xyz="0 0 1"/>'
        '<limit lower="-1" upper="1" effort="1" velocity="1"/></joint>'
        '<joint name="antenna_b" type="revolute"><parent link="antenna1"/><child link="antenna2"/><axis xyz="0 0 1"/>'
        '<origin xyz="0.1 0 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/>'
        '<mimic joint="antenna_a" multiplier="2" offset="0"/></joint>'
    )
    robot = parse_robot(text.replace("  <pkpmp", antenna + "\n  <pkpmp"))
    m = robot.model
    assert (
        m.joints[m.getJointId("antenna_b")].shortname() == "JointModelMimic"
        and m.joints[m.getJointId("antenna_b")].nv == 0
    )
    assert [h.joint for h in robot.held] == ["antenna_a"]  # outside every loop: held; its mimic follows
    with pytest.raises(RobotDescriptionError, match="actuator 'antenna_b' is a <mimic> joint"):
        parse_robot(text.replace("  <pkpmp", antenna + "\n  <pkpmp").replace('joint="mot2"', 'joint="antenna_b"'))


def _with_sphericals(name: str) -> tuple[pkpmp.Robot, pkpmp.Robot]:
    """The example as it is (revolute triples) and with every triple declared ``<spherical>``."""
    from pkpmp.mechanism.spherical import spherical_candidates

    robot = _robot(name)
    found = spherical_candidates(robot.model)
    block = "".join(f'    <spherical joints="{" ".join(g)}"/>\n' for g in found)
    return robot, parse_robot(robot.urdf_xml.replace("  </pkpmp>", block + "  </pkpmp>"), f"{name}_spherical.urdf")


def test_spherical_joints_merge_revolute_triples_without_changing_the_kinematics():
    """cad_hexapod's twelve ball joints as Pinocchio spherical joints (quaternions, no gimbal lock): the
    body schema is the revolute model's, and CasADi FK (which integrates the quaternion) inverts it."""
    revolute, spherical = _with_sphericals("cad_hexapod")
    assert len(spherical.sphericals) == 12 and spherical.model.nq == revolute.model.nq + 12
    assert spherical.model.nv == revolute.model.nv and spherical.mobility == revolute.mobility
    assert "12 revolute triples merged" in spherical.summary() and "note" not in spherical.summary()
    assert "12 chains of three revolutes meet in a point" in revolute.summary()
    np.testing.assert_allclose(spherical.home_pose, revolute.home_pose, atol=1e-10, rtol=0)
    T = torch.as_tensor(pkpmp.sample_workspace(revolute, 10, seed=4))
    q0, J0 = PinocchioKinematics(revolute).q_a_and_J_inv(T)
    q1, J1 = PinocchioKinematics(spherical).q_a_and_J_inv(T)
    np.testing.assert_allclose(q1.numpy(), q0.numpy(), atol=1e-10, rtol=0)
    np.testing.assert_allclose(J1.numpy(), J0.numpy(), atol=1e-9 * float(J0.abs().max()), rtol=0)
    fk = solve_fk(spherical, q1.numpy())
    assert fk.ok.all()
    np.testing.assert_allclose(fk.pose, T.numpy(), atol=1e-9, rtol=0)
    assert cross_check(spherical, n_poses=10, seed=2).agrees
    # the CAD closed form still applies: a spherical joint's centre is a leg's pivot
    from pkpmp.kinematics.closed_form import ClosedFormKinematics

    assert isinstance(geometric_schema(spherical), ClosedFormKinematics)
    np.testing.assert_allclose(geometric_schema(spherical).q_a(T).numpy(), q0.numpy(), atol=1e-10, rtol=0)


def test_bad_spherical_declarations_are_refused():
    import pinocchio as pin

    text = _robot("cad_hexapod").urdf_xml
    triple = "leg1_base_rx leg1_base_ry leg1_base_rz"

    def declare(joints: str, src: str = text) -> str:
        return src.replace("  </pkpmp>", f'    <spherical joints="{joints}"/>\n  </pkpmp>')

    # a frame on a link inside the triple has no place after the merge
    m = _robot("cad_hexapod").model
    first_link = next(f.name for f in m.frames if f.type == pin.FrameType.BODY and f.parentJoint == m.getJointId(
        triple.split()[0]))  # fmt: skip
    on_ball = (
        f'<link name="on_ball"/><joint name="fix" type="fixed"><parent link="{first_link}"/><child link="on_ball"/>'
    )
    on_ball = declare(triple, text.replace("  <pkpmp version", on_ball + "</joint>\n  <pkpmp version"))
    cases = [
        (declare("nope a b"), r"unknown joint 'nope'"),
        (declare("leg1_base_rx leg1_base_rx x"), "name three different revolute joints"),
        (declare("leg1_base_ry leg1_base_rx leg1_base_rz"), "must form a chain"),
        (declare("leg1_slider " + triple.split(" ", 1)[1]), r"'leg1_slider' is an actuator or held"),
        (on_ball.replace('<task frame="platform_centre"', '<task frame="on_ball"'), r"'on_ball' is on a link inside"),
    ]
    for variant, match in cases:
        with pytest.raises(RobotDescriptionError, match=match):
            parse_robot(variant)


def _three_revolutes(third_origin: str):
    import pinocchio as pin

    axes = {1: "1 0 0", 2: "0 1 0", 3: "0 0 1"}
    chain = "".join(
        f'<link name="l{i}"/><joint name="r{i}" type="revolute"><parent link="l{i - 1}"/><child link="l{i}"/>'
        f'<origin xyz="{third_origin if i == 3 else "0 0 0"}" rpy="{"0 0 0" if i == 3 else "0.1 0.2 0.3"}"/>'
        f'<axis xyz="{axes[i]}"/>'
        '<limit lower="-1" upper="1" effort="1" velocity="1"/></joint>'
        for i in (1, 2, 3)
    )
    tip = '<link name="tip"/><joint name="tip_fix" type="fixed"><parent link="l3"/><child link="tip"/>'
    return pin.buildModelFromXML(
        f'<robot name="c"><link name="l0"/>{chain}{tip}<origin xyz="0.1 0.2 0.3"/></joint></robot>'
    )


def test_a_spherical_joint_places_the_links_after_it_like_the_three_revolutes():
    """Independent of any robot: for random angles, the tip of three revolutes whose axes meet (the third
    origin offset along its own axis, as CAD exports do) sits where the merged spherical joint puts it
    with the same rotation, and revolutes whose axes miss each other are refused with the miss."""
    import pinocchio as pin

    from pkpmp.mechanism.spherical import merge_sphericals

    revolute = _three_revolutes("0 0 0.01")
    spherical, dropped = merge_sphericals(revolute, [("r1", "r2", "r3")])
    assert spherical.nq == 4 and spherical.nv == 3 and "l1" in dropped and "l2" in dropped
    rd, sd = revolute.createData(), spherical.createData()
    tip_r, tip_s = revolute.getFrameId("tip"), spherical.getFrameId("tip")
    for angles in np.random.default_rng(0).uniform(-1, 1, (5, 3)):
        pin.framesForwardKinematics(revolute, rd, angles)
        # the spherical joint's rotation, from its zero frame (the third revolute's) to the moved one
        zero = revolute.createData()
        pin.framesForwardKinematics(revolute, zero, np.zeros(3))
        R0, R = zero.oMi[3].rotation, rd.oMi[3].rotation
        quat = pin.Quaternion(R0.T @ R)
        pin.framesForwardKinematics(spherical, sd, np.r_[quat.coeffs()])
        np.testing.assert_allclose(sd.oMf[tip_s].homogeneous, rd.oMf[tip_r].homogeneous, atol=1e-12)
    with pytest.raises(RobotDescriptionError, match=r"the axes miss each other by [0-9.]+e\+03 um"):
        merge_sphericals(_three_revolutes("0.01 0 0"), [("r1", "r2", "r3")])


def test_continuous_joints_load_as_angles_on_every_path():
    """Passive joints written ``continuous`` (Pinocchio: ``(cos, sin)``, nq = 2) give the kinematics of the
    revolute file on the Pinocchio path and CasADi FK alike; a continuous joint outside the loops is held
    at its stated angle; a continuous actuator is read as a revolute and needs a stroke."""
    revolute = _robot("five_bar")
    text = revolute.urdf_xml
    for j in ("elbow1", "pivot"):
        text = text.replace(f'<joint name="{j}" type="revolute">', f'<joint name="{j}" type="continuous">')
    wheel = (
        '<link name="wheel"/><joint name="wheel_spin" type="continuous"><parent link="base"/><child link="wheel"/>'
        '<axis xyz="0 0 1"/></joint>\n  <pkpmp version'
    )
    text = text.replace("  <pkpmp version", wheel).replace(
        "  </pkpmp>", '    <hold joint="wheel_spin" value="2.5"/>\n  </pkpmp>'
    )
    robot = parse_robot(text)
    m = robot.model
    assert m.nq == revolute.model.nq + 4 and m.nv == revolute.model.nv + 1  # (cos, sin) each, and the wheel
    assert [(h.joint, h.value) for h in robot.held] == [("wheel_spin", 2.5)]
    iq = m.joints[m.getJointId("wheel_spin")].idx_q
    np.testing.assert_allclose(robot.home_q[iq : iq + 2], [np.cos(2.5), np.sin(2.5)], atol=1e-15)
    np.testing.assert_allclose(robot.home_pose, revolute.home_pose, atol=1e-12)
    T = torch.as_tensor(pkpmp.sample_workspace(revolute, 8, seed=1))
    q0, J0 = PinocchioKinematics(revolute).q_a_and_J_inv(T)
    q1, J1 = PinocchioKinematics(robot).q_a_and_J_inv(T)
    np.testing.assert_allclose(q1.numpy(), q0.numpy(), atol=1e-12, rtol=0)
    np.testing.assert_allclose(J1.numpy(), J0.numpy(), atol=1e-10, rtol=0)
    fk = solve_fk(robot, q1.numpy())
    assert fk.ok.all()
    np.testing.assert_allclose(fk.pose, T.numpy(), atol=1e-10, rtol=0)
    assert cross_check(robot, n_poses=8, seed=1).agrees
    # a continuous motor is an angle with the block's stroke; without one it is refused, naming --stroke
    motor = parse_robot(text.replace('<joint name="mot1" type="revolute">', '<joint name="mot1" type="continuous">'))
    assert motor.model.joints[motor.model.getJointId("mot1")].nq == 1  # read as a revolute
    np.testing.assert_allclose(motor.home_pose, robot.home_pose, atol=1e-12)
    bare = re.sub(r'<actuator joint="mot1"[^>]*/>', '<actuator joint="mot1"/>', text)
    with pytest.raises(RobotDescriptionError, match=r"actuator 'mot1' has no stroke: .* or --stroke mot1=MIN:MAX"):
        parse_robot(bare.replace('<joint name="mot1" type="revolute">', '<joint name="mot1" type="continuous">'))


def test_a_typo_in_the_block_is_refused_not_ignored():
    text = _robot("five_bar").urdf_xml
    cases = [
        (text.replace('<actuator joint="mot2"', '<acuator joint="mot2"'), r"unknown element <acuator>; valid: "),
        (text.replace('<actuator joint="mot2"', '<actuator jiont="mot2"'), r"<actuator>: unknown attribute 'jiont'"),
        (text.replace("<task frame", "<task fame"), r"<task>: unknown attribute 'fame'; valid: coordinates, frame"),
        (
            text.replace("  </pkpmp>", '    <hold joint="elbow1" vaule="0.2"/>\n  </pkpmp>'),
            r"unknown attribute 'vaule'",
        ),
    ]
    for variant, match in cases:
        with pytest.raises(RobotDescriptionError, match=match):
            parse_robot(variant)


@pytest.mark.parametrize("name", ["five_bar_3d", "cad_hexapod", "stewart_sim"])
def test_closure_equations_from_constraint_models_and_from_frames_agree(name):
    """The closures by Pinocchio's constraint models (the fast path) and by frame Jacobians (models with
    mimic joints): the same residual, the same exact Jacobian, away from assembly too."""
    import pinocchio as pin

    robot = pkpmp.load_robot(name)
    mech = robot.build_mechanism()
    rng = np.random.default_rng(0)
    for _ in range(3):
        q = pin.integrate(robot.model, robot.home_q, 0.05 * rng.standard_normal(robot.model.nv))
        mech.update(q)
        r_fast, J_fast = mech.closure_residual()
        r_frames, J_frames = mech._closure_residual_frames(jacobian=True)
        assert np.abs(r_fast).max() > 1e-4  # not assembled: the nonlinear terms count
        np.testing.assert_allclose(r_fast, r_frames, atol=1e-13, rtol=0)
        np.testing.assert_allclose(J_fast, J_frames, atol=1e-12, rtol=0)


def test_mixed_prismatic_and_revolute_actuators():
    """The guide's five-bar with its left crank replaced by a slider along y: one prismatic and one revolute
    actuator; kinematics agree three ways and PMP reaches a target that FK confirms."""
    from test_docs import _complete_examples

    (text,) = _complete_examples()
    slider = (
        '<joint name="mot1" type="prismatic">\n    <parent link="base"/><child link="prox1"/>\n'
        '    <origin xyz="0 -0.05 0"/><axis xyz="0 1 0"/>\n    <limit lower="-0.02" upper="0.02" effort="10" '
        'velocity="5"/>\n  </joint>'
    )
    crank = re.search(r'<joint name="mot1" type="revolute">.*?</joint>', text, flags=re.S).group(0)
    robot = parse_robot(text.replace(crank, slider), "slider_five_bar.urdf")
    assert [a.kind for a in robot.actuators] == ["prismatic", "revolute"] and robot.mobility.idle == 0
    rep = cross_check(robot, n_poses=20, seed=2)
    assert rep.agrees, "\n".join(rep.lines(robot))
    target = robot.home_pose + 0.5 * (robot.workspace_upper - robot.home_pose)
    res = run_pmp(PinocchioKinematics(robot), target_pose=torch.as_tensor(target), cfg=PMPConfig(duration=3.0))
    assert res.status == ("ok",)
    np.testing.assert_allclose(res.final_pose[0].numpy(), target, atol=1e-9, rtol=0)
    assert pkpmp.fk_cross_check(res).position_disagreement[0] < 1e-8
