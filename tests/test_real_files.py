"""Robot files as people write them: start poses, CAD tolerances, unlimited motors, declared outputs,
several limbs, MJCF as MuJoCo reads it.

References: MuJoCo's own forward kinematics (``mj_kinematics``) and constraint violations for every MJCF
(the probes of ``tests/probes.py`` and the Reachy Mini file in ``../shared/external_robots``, meshes
stripped so that MuJoCo loads it); CasADi FK and central differences through ``cross_check``; the
written file of ``pkpmp import`` against its source.
"""

from __future__ import annotations

import pathlib

import mujoco_reference as mr
import numpy as np
import pinocchio as pin
import probes
import pytest
import torch
from conftest import EXTERNAL, needs_external

from pkpmp.cli import main
from pkpmp.errors import ConfigError, InputFileError, RobotDescriptionError
from pkpmp.importer import import_description, same_robot_gap
from pkpmp.kinematics.crosscheck import cross_check
from pkpmp.robot.loader import load_robot

REACHY = None if EXTERNAL is None else EXTERNAL / "reachy_mini" / "reachy_mini.xml"


def _write(tmp_path: pathlib.Path, name: str, text: str) -> pathlib.Path:
    return probes.write(tmp_path, name, text)


# --- MJCF as MuJoCo reads it ---------------------------------------------------------------------------------


MJCF_PROBES = {
    "keyframe": dict(keyframe=True),
    "root offset": dict(root_pos="0.1 0 0.5", keyframe=True),
    "two default sections": dict(split_defaults=True, keyframe=True),
    "unlimited hinges": dict(unlimited=True, keyframe=True),
    "free root": dict(free_root=True, keyframe=True, root_pos="0.3 0.2 0.1"),
}


@pytest.mark.parametrize("probe", list(MJCF_PROBES))
def test_mjcf_frames_and_sites_are_where_mujoco_puts_them(tmp_path, probe):
    text = probes.five_bar_mjcf(**MJCF_PROBES[probe])
    robot = load_robot(_write(tmp_path, "probe.xml", text))
    m, _ = mr.load(text)
    rng = np.random.default_rng(0)
    for _ in range(5):  # seeded configurations around the keyframe: the tree, assembled or not
        errors = mr.frame_errors(robot.model, m, mr.seeded_qpos(m, rng, m.key_qpos[0]))
        assert {"base", "crank1", "rod2", "tip1", "tip2", "effector"} <= set(errors)
        assert max(errors.values()) < 1e-9, errors
    # the assembled home: MuJoCo's equality constraints hold there, and the output is MuJoCo's site
    qpos = mr.qpos_of(robot.model, m, robot.home_q, m.key_qpos[0])
    d = mr.mujoco.MjData(m)
    d.qpos[:] = qpos
    mr.mujoco.mj_forward(m, d)
    assert np.abs(d.efc_pos[d.efc_type == mr.mujoco.mjtConstraint.mjCNSTR_EQUALITY]).max() < 1e-9
    site = d.site_xpos[mr.mujoco.mj_name2id(m, mr.mujoco.mjtObj.mjOBJ_SITE, "effector")]
    np.testing.assert_allclose(robot.home_pose, site[[0, 2]], atol=1e-9)  # task [x z] in MuJoCo's world


def test_the_3rps_mjcf_of_the_import_tests_is_where_mujoco_puts_it():
    """tests/data/rps3/rps3.xml (degrees, classes, a ball joint, connects): every body and site at seeded
    configurations, and MuJoCo's constraints at pkpmp's home."""
    path = pathlib.Path(__file__).parent / "data" / "rps3" / "rps3.xml"
    robot = load_robot(path)
    m, _ = mr.load(path.read_text())
    rng = np.random.default_rng(2)
    for _ in range(5):
        errors = mr.frame_errors(robot.model, m, mr.seeded_qpos(m, rng))
        assert len(errors) >= 8 and max(errors.values()) < 1e-9, errors
    d = mr.mujoco.MjData(m)
    d.qpos[:] = mr.qpos_of(robot.model, m, robot.home_q)
    mr.mujoco.mj_forward(m, d)
    assert np.abs(d.efc_pos[d.efc_type == mr.mujoco.mjtConstraint.mjCNSTR_EQUALITY]).max() < 1e-9


def test_the_root_body_placement_puts_poses_in_mujocos_world(tmp_path):
    at = load_robot(_write(tmp_path, "a.xml", probes.five_bar_mjcf(keyframe=True)))
    moved = load_robot(_write(tmp_path, "b.xml", probes.five_bar_mjcf(root_pos="0.1 0 0.5", keyframe=True)))
    assert moved.task.reference == "world"
    np.testing.assert_allclose(moved.home_pose - at.home_pose, [0.1, 0.5], atol=1e-12)
    np.testing.assert_allclose(moved.workspace_lower - at.workspace_lower, [0.1, 0.5], atol=1e-9)


def test_a_keyframe_gives_the_branch_and_the_start_is_reported(tmp_path):
    robot = load_robot(_write(tmp_path, "k.xml", probes.five_bar_mjcf(keyframe=True)))
    assert robot.inferred["start"] == "the MJCF keyframe 'home', then assembled"
    values = pin.neutral(robot.model)
    q = robot.home_q
    elbows = [robot.model.joints[robot.model.getJointId(n)] for n in ("elbow1", "elbow2")]
    angles = [np.arctan2(q[j.idx_q + 1], q[j.idx_q]) if j.nq == 2 else q[j.idx_q] for j in elbows]
    assert angles[0] < 0 < angles[1], angles  # elbows out, as the keyframe has them (not the mirror branch)
    assert values is not None
    # --home overrides the keyframe: the mirror branch (elbows in) is another assembly of the same motors
    mirror = load_robot(tmp_path / "k.xml", home=["elbow1=0.9", "elbow2=-0.9", "mot1=1.6", "mot2=1.5"])
    assert mirror.inferred["start"] == "the configuration given (--home), then assembled"
    assert not np.allclose(mirror.home_pose, robot.home_pose, atol=1e-3)


def test_geoms_kinematics_does_not_need_and_free_joints_never_block_a_load(tmp_path):
    sdf = load_robot(_write(tmp_path, "s.xml", probes.five_bar_mjcf(keyframe=True, sdf_geom=True)))
    plain = load_robot(_write(tmp_path, "p.xml", probes.five_bar_mjcf(keyframe=True)))
    np.testing.assert_allclose(sdf.home_pose, plain.home_pose, atol=1e-12)
    free = load_robot(_write(tmp_path, "f.xml", probes.five_bar_mjcf(keyframe=True, free_root=True)))
    assert "free joint fixed" in free.inferred["fixed base"]
    np.testing.assert_allclose(free.home_pose - plain.home_pose, [0.1, 0.5], atol=1e-12)  # the keyframe's pose


def test_unlimited_motors_get_the_default_stroke_or_the_given_one(tmp_path):
    path = _write(tmp_path, "u.xml", probes.five_bar_mjcf(keyframe=True, unlimited=True))
    robot = load_robot(path)
    assert "no limits in the source: a default of +-0.25 rad" in robot.inferred["stroke mot1"]
    np.testing.assert_allclose(robot.stroke_upper - robot.stroke_lower, [0.5, 0.5])
    given = load_robot(path, strokes=["mot1=1.7:2.3"])
    assert given.inferred["stroke mot1"] == "given" and given.stroke_lower[0] == 1.7


def test_a_joint_coupling_is_a_mimic_joint_checked_against_mujoco(tmp_path):
    """``<equality><joint>`` mirrors the second crank: a one-motor five-bar; MuJoCo's constraint holds at
    pkpmp's home and the frames agree where the coupling holds."""
    text = (
        probes.five_bar_mjcf(keyframe=True)
        .replace("</equality>", '  <joint joint1="mot2" joint2="mot1" polycoef="3.14 -1 0 0 0"/>\n  </equality>')
        .replace('    <position name="m2" joint="mot2"/>\n', "")
        .replace(  # keyframe on the coupling: mot2 = 3.14 - mot1
            f"{probes.FIVE_BAR_HOME['mot2']} {probes.FIVE_BAR_HOME['elbow2']}", "1.14 0.906"
        )
    )
    robot = load_robot(_write(tmp_path, "c.xml", text))
    assert robot.n_act == 1 and "mimic mot2" in robot.inferred
    m, _ = mr.load(text)
    rng = np.random.default_rng(1)
    for _ in range(3):
        qpos = mr.seeded_qpos(m, rng, m.key_qpos[0])
        names = mr.joint_qpos(m)
        qpos[names["mot2"]] = 3.14 - qpos[names["mot1"]]  # the coupling
        assert max(mr.frame_errors(robot.model, m, qpos).values()) < 1e-9
    not_linear = text.replace('polycoef="3.14 -1 0 0 0"', 'polycoef="3.14 -1 0.2 0 0"')
    with pytest.raises(RobotDescriptionError, match="is not linear"):
        load_robot(_write(tmp_path, "n.xml", not_linear))


@needs_external
@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_reachy_mini_loads_as_it_is_and_its_home_is_mujocos():
    """The Reachy Mini MJCF (several top-level defaults, sites as closure anchors, antennas and a body yaw
    beside the head mechanism): it loads as it is, the head is the output, the antennas and the body yaw
    held; the head's home pose equals MuJoCo's at the same configuration, where MuJoCo's five connect
    constraints hold, and every body and site is where MuJoCo puts it."""
    robot = load_robot(REACHY)
    assert robot.task.frame == "xl_330" and robot.n_act == 6
    assert {h.joint for h in robot.held} >= {"left_antenna", "right_antenna", "yaw_body"}
    m, _ = mr.load(mr.without_meshes(REACHY.read_text()))
    qpos = mr.qpos_of(robot.model, m, robot.home_q)
    M = mr.body_pose(m, qpos, "xl_330")
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, robot.home_q)
    P = data.oMf[robot.frame_id("xl_330")]
    assert np.linalg.norm(P.translation - M.translation) < 1e-6  # within 1 um (measured: 1e-16)
    assert np.linalg.norm(pin.log3(P.rotation.T @ M.rotation)) < 1e-9
    d = mr.mujoco.MjData(m)
    d.qpos[:] = qpos
    mr.mujoco.mj_forward(m, d)
    assert np.abs(d.efc_pos[d.efc_type == mr.mujoco.mjtConstraint.mjCNSTR_EQUALITY]).max() < 1e-9
    rng = np.random.default_rng(0)
    assert max(mr.frame_errors(robot.model, m, mr.seeded_qpos(m, rng)).values()) < 1e-9


@pytest.mark.slow
@needs_external
def test_pkpmp_check_passes_on_reachy_mini_and_hold_moves_an_antenna(capsys):
    assert main(["check", str(REACHY), "--poses", "30"]) == 0
    out = capsys.readouterr().out
    assert "held       left_antenna" in out and "held       right_antenna" in out and "held       yaw_body" in out
    assert "all methods agree" in out
    lifted = load_robot(REACHY, hold=["left_antenna=0.5"])  # an antenna is not part of the task
    assert lifted.inferred["held left_antenna"] == "given (--hold)"
    np.testing.assert_allclose(lifted.home_pose, load_robot(REACHY).home_pose, atol=1e-12)


# --- URDF + closure YAML: joints, tolerance ---------------------------------------------------------------------


def _five_bar(tmp_path: pathlib.Path, name: str, **kw) -> pathlib.Path:
    urdf, yaml = probes.five_bar_urdf(**kw)
    _write(tmp_path, f"{name}.yaml", yaml)
    return _write(tmp_path, f"{name}.urdf", urdf)


def test_continuous_joints_on_any_axis_inside_a_loop_check(tmp_path, capsys):
    path = _five_bar(tmp_path, "cont", continuous=True)  # every joint continuous about 0 -1 0, motors unlimited
    assert main(["check", str(path), *[f"--home={h}" for h in probes.home_options()], "--poses", "10"]) == 0
    out = capsys.readouterr().out
    assert "internal error" not in out and "all methods agree" in out
    assert "motor mot1: a continuous joint in the source: read as a revolute motor" in out
    robot = load_robot(path, home=probes.FIVE_BAR_HOME)
    assert robot.mobility.actuated == 2 and robot.mobility.idle == 0
    assert np.all(robot.stroke_upper - robot.stroke_lower == 0.5)  # the default stroke
    assert cross_check(robot, n_poses=10, seed=1).agrees


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_a_cad_rounded_right_angle_is_closed_and_keeps_its_mobility(tmp_path):
    """``rpy="1.57075 0 0"`` for a right angle: the motors' axes 46 urad from parallel, the 6-D closure open
    by 13 um; within the CAD tolerance the closure frame is moved (reported), the loop keeps an independent
    subset of rows, and the mechanism has its two degrees of freedom and checks like the exact one."""
    exact = load_robot(_five_bar(tmp_path, "exact"), home=probes.FIVE_BAR_HOME)
    path = _five_bar(tmp_path, "cad", turn1="1.57075")
    with pytest.raises(RobotDescriptionError, match=r"closure tolerance 0 m, 0 rad.*--closure-tolerance"):
        load_robot(path, home=probes.FIVE_BAR_HOME, closure_tolerance=0)
    robot = load_robot(path, home=probes.FIVE_BAR_HOME)
    assert "open by 1.29e-05 m, 4.63e-05 rad" in robot.inferred["closure loop1"]
    assert robot.closures[0].frame_b == "tip2_cad" and robot.closures[0].rows == ("x", "y", "rz")
    assert robot.mobility.mobility == 2 and robot.mobility.closure_rank == 3
    assert robot.pose_names == exact.pose_names == ("x", "z")
    assert cross_check(robot, n_poses=10, seed=1).agrees
    np.testing.assert_allclose(robot.home_pose, exact.home_pose, atol=2e-5)  # the rounding, not more
    out = tmp_path / "cad_pkpmp.urdf"
    _, gap = import_description(path, out, home=probes.FIVE_BAR_HOME)
    written = load_robot(out)
    assert 'rows="x y rz"' in out.read_text() and gap <= 1e-12
    assert same_robot_gap(robot, written) <= 1e-12 and written.geometry_hash == robot.geometry_hash


def test_an_mjcf_connect_is_closed_at_qpos0_as_mujoco_defines_it(tmp_path):
    """MuJoCo's body-based ``<connect>`` places body2's anchor at ``qpos0``; a file whose joints have
    ``ref`` is assembled there, not at q = 0 (where it is open by 13 mm)."""
    text = probes.five_bar_mjcf(keyframe=False).replace('<joint name="elbow1"/>', '<joint name="elbow1" ref="-0.905"/>')
    text = text.replace('<joint name="elbow2"/>', '<joint name="elbow2" ref="0.906"/>')
    for k, v in (("mot1", 2.0), ("mot2", 1.14)):
        text = text.replace(f'<joint name="{k}" range', f'<joint name="{k}" ref="{v}" range')
    robot = load_robot(_write(tmp_path, "ref.xml", text))
    assert robot.inferred["start"].startswith("qpos0")
    m, _ = mr.load(text)
    d = mr.mujoco.MjData(m)
    d.qpos[:] = mr.qpos_of(robot.model, m, robot.home_q)
    mr.mujoco.mj_forward(m, d)
    assert np.abs(d.efc_pos[d.efc_type == mr.mujoco.mjtConstraint.mjCNSTR_EQUALITY]).max() < 1e-9


# --- several outputs ----------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def quadruped(tmp_path_factory):
    folder = tmp_path_factory.mktemp("quadruped")
    urdf, yaml = probes.quadruped_urdf()
    _write(folder, "quadruped.yaml", yaml)
    path = _write(folder, "quadruped.urdf", urdf)
    return path, load_robot(path, home=probes.quadruped_home())


def test_four_five_bar_legs_load_as_one_robot_with_a_stacked_task(quadruped):
    _, robot = quadruped
    assert [o.frame for o in robot.outputs] == ["foot_fl", "foot_fr", "foot_hl", "foot_hr"]
    assert robot.n_pose == 8 and robot.n_act == 8 and robot.mobility.mobility == 8
    assert robot.pose_names[:2] == ("foot_fl.x", "foot_fl.z")
    assert cross_check(robot, n_poses=8, seed=0).agrees


@pytest.mark.slow
def test_pkpmp_move_moves_all_four_feet_to_their_targets(quadruped, tmp_path, capsys):
    path, robot = quadruped
    target = robot.home_pose + np.array([0.01, 0.01, -0.01, -0.005, 0.01, -0.003, -0.01, 0.008])
    args = ["move", str(path), *[f"--home={k}={v}" for k, v in probes.quadruped_home().items()], "--target-pose",
            *[f"{v:.6f}" for v in target], "--out", str(tmp_path / "mv")]  # fmt: skip
    assert main(args) == 0
    assert "status ok" in capsys.readouterr().out
    z = np.load(tmp_path / "mv" / "trajectory.npz")
    from pkpmp.kinematics import solve_fk

    fk = solve_fk(
        robot, z["q_a"][-1].reshape(1, -1)
    )  # CasADi FK of the final actuator values: every foot at its target
    assert fk.ok.all()
    np.testing.assert_allclose(fk.pose[0], np.round(target, 6), atol=1e-6)
    data = robot.model.createData()  # and Pinocchio's frames, foot by foot
    from pkpmp.kinematics import PinocchioKinematics

    q = PinocchioKinematics(robot).assemble(fk.pose).q[0]
    pin.framesForwardKinematics(robot.model, data, q)
    for k, leg in enumerate(probes.QUADRUPED_LEGS):
        p = data.oMf[robot.frame_id(f"foot_{leg}")].translation
        np.testing.assert_allclose(p[[0, 2]], np.round(target, 6)[2 * k : 2 * k + 2], atol=1e-6)


def test_the_pinn_refuses_several_outputs_with_what_to_do(quadruped):
    from pkpmp.learn import build_model

    with pytest.raises(ConfigError, match=r"places one rigid output body.*4 outputs.*--model ann"):
        build_model(quadruped[1], "pinn")
    ann = build_model(quadruped[1], "ann", hidden=(8,))
    q, J = ann.q_a_and_J_inv(torch.as_tensor(quadruped[1].home_pose))
    assert q.shape == (8,) and J.shape == (8, 8)


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_task_frame_alone_infers_its_coordinates_and_import_writes_the_stacked_task(quadruped, tmp_path):
    path, _ = quadruped
    held = [f"mot{k}_{leg}={probes.FIVE_BAR_HOME[f'mot{k}']}" for leg in ("fr", "hl") for k in (1, 2)]
    two = load_robot(path, home=probes.quadruped_home(), task=["foot_fl", "foot_hr:x,z"], hold=held)
    assert [o.frame for o in two.outputs] == ["foot_fl", "foot_hr"] and two.n_act == 4
    assert two.pose_names == ("foot_fl.x", "foot_fl.z", "foot_hr.x", "foot_hr.z")
    assert "held mot1_fr" in two.inferred and cross_check(two, n_poses=5, seed=0).agrees
    out = tmp_path / "q.urdf"
    with pytest.raises(RobotDescriptionError, match=r"actuator\(s\) \['mot1_fr', 'mot2_fr'\] can move while the task"):
        import_description(path, out, home=probes.quadruped_home(), task=["foot_fl"])  # 8 motors, 2 coordinates
    assert not out.exists()
    _, gap = import_description(path, out, home=probes.quadruped_home())
    assert out.read_text().count("<task ") == 4 and gap <= 1e-12
    assert load_robot(out).pose_names == load_robot(path, home=probes.quadruped_home()).pose_names


# --- the abuse items ---------------------------------------------------------------------------------------------


def test_a_checkpoint_with_non_finite_weights_or_foreign_normalisation_is_refused(tmp_path):
    from pkpmp.learn import build_model
    from pkpmp.learn.checkpoint import load_schema, save_schema

    robot = load_robot("stewart_sim")
    model = build_model(robot, "ann", hidden=(8,))
    good = save_schema(model, tmp_path / "good.pt")
    assert load_schema(good, robot) is not None
    blob = torch.load(good, weights_only=True)
    nan = dict(blob, state_dict={k: (torch.full_like(v, float("nan")) if k.startswith("net.") else v)
                                 for k, v in blob["state_dict"].items()})  # fmt: skip
    torch.save(nan, tmp_path / "nan.pt")
    with pytest.raises(InputFileError, match="hold NaN or infinity"):
        load_schema(tmp_path / "nan.pt", robot)
    wide = dict(blob, state_dict=dict(blob["state_dict"], q_lo=blob["state_dict"]["q_lo"] - 0.1))
    torch.save(wide, tmp_path / "wide.pt")
    with pytest.raises(InputFileError, match="stored normalisation 'q_lo' disagrees with stewart_sim's"):
        load_schema(tmp_path / "wide.pt", robot)


def test_blocks_and_strokes_a_user_gets_wrong_are_refused_with_the_values(tmp_path):
    text = (pathlib.Path(__file__).parents[1] / "urdf" / "stewart_sim.urdf").read_text()
    with pytest.raises(RobotDescriptionError, match=r"version='99'.*reads block versions 1, 2"):
        load_robot(_write(tmp_path, "v.urdf", text.replace('<pkpmp version="1"', '<pkpmp version="99"', 1)))
    block = text[text.index("<pkpmp") : text.index("</pkpmp>") + len("</pkpmp>")]
    with pytest.raises(RobotDescriptionError, match="has 2 <pkpmp> blocks"):
        load_robot(_write(tmp_path, "two.urdf", text.replace("</robot>", block + "\n</robot>")))
    with pytest.raises(RobotDescriptionError, match=r"leg1_actuator 483.220 mm outside \[550.000, 650.000\]"):
        load_robot("stewart_sim", strokes=["leg1_actuator=0.55:0.65"])


# --- files by other authors --------------------------------------------------------------------------------------


@needs_external
@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_a_stewart_platform_whose_closures_live_in_simulator_code_loads_with_a_five_line_yaml(tmp_path):
    """mlayek21's Fusion 360 Stewart platform: its URDF has the six legs open (its PyBullet code welds each
    leg's end to the platform, ``JOINT_FIXED``); the user writes those five welds (the sixth leg carries the
    platform) in a YAML beside it. Its universal-joint origins sit 36 mm apart along their axes and its axes
    meet within 0.06 um: the closed form is refused (it would be off by about that) and the Pinocchio path
    agrees three ways."""
    urdf = EXTERNAL / "mlayek21_stewart" / "Stewart.urdf"
    (tmp_path / "Stewart.urdf").write_bytes(urdf.read_bytes())  # a user's working copy, with the YAML beside it
    ends = {1: "J1T1", 2: "J2T1", 3: "J3T_1", 4: "J4T1", 5: "J5T_1"}
    pairs = ", ".join(f"[J{k}B{'_' if k == 1 else ''}1, {t}]" for k, t in ends.items())
    motors = ", ".join(f"Slider_{k}" for k in range(13, 19))
    (tmp_path / "Stewart.yaml").write_text(
        f"closed_loop: [{pairs}]\ntype: [6d, 6d, 6d, 6d, 6d]\nname_mot: [{motors}]\n"
    )
    robot = load_robot(tmp_path / "Stewart.urdf")
    assert robot.task.frame == "TOP1" and robot.pose_names == ("x", "y", "z", "roll", "pitch", "yaw")
    assert robot.mobility.mobility == 6 and robot.inferred["stroke Slider_13"] == "the source's joint limits"
    from pkpmp.errors import KinematicsError
    from pkpmp.kinematics import ClosedFormKinematics, PinocchioKinematics, geometric_schema

    with pytest.raises(KinematicsError, match=r"axes miss each other by 0\.0\d+ um"):
        ClosedFormKinematics(robot)
    assert isinstance(geometric_schema(robot), PinocchioKinematics)
    assert cross_check(robot, n_poses=10, seed=0).agrees


def test_the_project_contains_only_what_it_wrote():
    """No tracked file shares five consecutive lines with a description by another author (leading and
    trailing spaces ignored); the corpus is read where it is."""
    import subprocess

    if EXTERNAL is None:
        pytest.skip("the corpus ../shared/external_robots is not here")
    root = pathlib.Path(__file__).resolve().parents[1]

    def windows(text: str) -> set[tuple[str, ...]]:
        lines = [ln.strip() for ln in text.splitlines()]
        return {tuple(lines[i : i + 5]) for i in range(len(lines) - 4) if any(lines[i : i + 5])}

    theirs: set[tuple[str, ...]] = set()
    for f in EXTERNAL.rglob("*"):
        if f.is_file():
            theirs |= windows(f.read_text(errors="replace"))
    listed = subprocess.run(["git", "ls-files", "-z"], cwd=root, capture_output=True, text=True, check=True).stdout
    shared = {}
    for name in filter(None, listed.split("\0")):
        path = root / name
        if path.is_file() and path.stat().st_size < 5_000_000:
            common = windows(path.read_text(errors="replace")) & theirs
            if common:
                shared[name] = next(iter(common))
    assert not shared, shared
