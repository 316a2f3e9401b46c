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
from pkpmp.errors import ConfigError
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
        "five_bar",
        pytest.param("stewart_sim", marks=pytest.mark.slow),
        pytest.param("delta_rotary", marks=pytest.mark.slow),
    ],
)
def test_an_exported_file_reimports_as_the_same_mechanism(name, tmp_path, capsys):
    """``pkpmp export mjcf`` then ``pkpmp check robot.xml``: the file loads through pkpmp's MJCF importer (the
    servos' ctrl offset read back as the actuator coordinate's), and at 20 seeded poses of the original's
    workspace its Pinocchio assembly gives the same q_a and J_inv as the original's (1e-9: assembly tolerance)."""
    from pkpmp.kinematics import PinocchioKinematics

    robot = load_robot(name)
    path = tmp_path / f"{name}.xml"
    assert main(["export", "mjcf", name, "--out", str(path)]) == 0
    assert main(["check", str(path), "--poses", "20"]) == 0
    assert "all methods agree" in capsys.readouterr().out
    again = load_robot(path)
    assert again.task.coordinates == robot.task.coordinates and again.n_act == robot.n_act
    assert np.allclose(again.stroke_lower, robot.stroke_lower) and np.allclose(again.stroke_upper, robot.stroke_upper)
    poses = torch.as_tensor(sample_workspace(robot, 20, seed=0))
    q_a, J_inv = PinocchioKinematics(robot).q_a_and_J_inv(poses)
    q_a2, J_inv2 = PinocchioKinematics(again).q_a_and_J_inv(poses)
    assert float((q_a - q_a2).abs().max()) < 1e-9 and float((J_inv - J_inv2).abs().max()) < 1e-9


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
@pytest.mark.parametrize(
    "name",
    ["robot_delta", "cassie_like", "wl16_like", "digit_like", "talos_like", "5bar_linkage", "5bar_linkage_iso3d",
     "5bar_linkage_iso6d"],
)  # fmt: skip
def test_imported_gepetto_robots_export_and_agree(name):
    """Every Gepetto robot pkpmp loads (kangaroo_like and disney_like it refuses, with reasons) exports and MuJoCo
    agrees within 1 um; the 5bar_linkage's description gives two links 6.5e5 kg and its drives 1 N m: the export
    says its servos saturate (the fourth solver runs without force limits, the plant with them)."""
    robot = load_robot(GEPETTO / name / "robot.urdf")
    solver = MujocoSolver(robot)
    if name == "5bar_linkage":
        assert any("the description gives sphere 6.54e+05 kg" in n for n in solver.export.notes)
        assert sum("the plant's servo saturates" in n for n in solver.export.notes) == 2
    poses = sample_workspace(robot, 2, seed=1)
    for T, q in zip(poses, geometric_schema(robot).q_a(torch.as_tensor(poses)).numpy()):
        res = solver.solve(q)
        assert res.settled and np.abs(res.pose - T).max() < 1e-6


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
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


# --- the plant behind the CANopen drives -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def stewart_motion():
    from pkpmp.pmp import PMPConfig, run_pmp

    robot = load_robot("stewart_sim")
    target = robot.home_pose + np.array([0.01, 0.0, 0.01, 0.0, 0.03, 0.0])
    res = run_pmp(geometric_schema(robot), target_pose=target, cfg=PMPConfig(duration=1.2, tau=0.8))
    return robot, target, res.q_a[:, 0].numpy()


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_the_drives_move_the_mujoco_plant_and_its_tracker_ends_on_the_target(stewart_motion):
    """Gravity off: every set-point acknowledged, the simulated joints reported as the drives' positions (within
    the servo's lag of the set-points), the tracker within 10 um / urad of the target at the end (set-points are 1 um
    counts). Gravity on: the same
    motion ends lower by the servos' compliance under the platform's weight (microns, not millimetres)."""
    from pkpmp.bus import stream_trajectory
    from pkpmp.sim.plant import MujocoPlant

    robot, target, q = stewart_motion
    log = stream_trajectory(robot, q, 0.004, plant=MujocoPlant(robot, gravity=False))
    c = log.counts()
    assert log.stopped_at is None and c["acked"] == c["total"] == q.size
    assert np.nanmax(np.abs(log.actual - log.commanded)) < 2e-3  # the lag, not a model mismatch
    assert np.abs(log.plant_pose - target).max() < 1e-5  # set-points travel as 1 um counts
    sag = stream_trajectory(robot, q, 0.004, plant=MujocoPlant(robot)).plant_pose - target
    assert -1e-4 < sag[2] < -1e-6


def test_a_servo_at_its_force_limit_falls_behind_and_the_drive_reports_a_following_error(stewart_motion):
    """The plant's servos limited to 1 N (the platform's weight needs more): under gravity the legs give way, the
    drives' following error window trips (EMCY 0x8611) and the host quick-stops, as on a real machine."""
    from pkpmp.bus import FakeDrives, Streamer
    from pkpmp.sim.plant import MujocoPlant

    robot, _, q = stewart_motion
    plant = MujocoPlant(robot)
    plant.model.actuator_forcerange[:] = [-1.0, 1.0]
    drives = FakeDrives(robot, channel="plant_sat", plant=plant, initial_reported=q[0])
    streamer = Streamer(robot, channel="plant_sat", drives=drives, drive_following_window=0.002)
    with drives, streamer:
        log = streamer.stream(q, 0.004)
    assert log.stopped_at is not None
    assert any("0x8611" in e for _, e in log.events), log.events[:3]


def test_the_tool_sensor_reads_a_push_as_the_external_wrench_in_task_coordinates():
    """10 N pushed on the tool along +x of the base (MuJoCo's xfrc_applied) reads as +10 N along x (and the tool's
    own 1 g weight along -z), after the servos settle."""
    from pkpmp.sim.plant import MujocoPlant

    robot = load_robot("stewart_sim")
    plant = MujocoPlant(robot)
    tool = plant.model.body("tool").id
    plant.data.xfrc_applied[tool, :3] = [10.0, 0.0, 0.0]
    plant.advance(1.0)
    w = plant.task_wrench()
    assert w[0] == pytest.approx(10.0, rel=1e-3) and w[2] == pytest.approx(-1e-3 * 9.81, rel=0.05)
    assert np.abs(w[3:]).max() < 1e-3  # through the tool's centre: no torque


@pytest.mark.slow  # a 3 s closed loop on the plant
def test_a_force_limited_approach_stops_pressing_with_the_force_the_admittance_law_predicts():
    """The platform rises onto a ceiling (a rigid MuJoCo box), its PMP target 0.5 mm beyond it, the tool's measured
    wrench in the admittance law: it stops at the surface pressing with the force at which the law balances,
    F = (1 - B_Q) K (z_target - z(q_measured)) / A_w (z(q_measured): the forward kinematics of the legs the drives
    report; the mechanism's own compliance puts the tracker lower), within 2 %, and stays there (the last 0.4 s
    within 1 %); the stability check is given the stiffness from the commanded pose to the contact force (servos,
    mechanism and surface in series: 3.2e5 N/m measured by settling the plant against the box)."""
    from pkpmp.bus import FakeDrives, Streamer, run_pmp_on_bus
    from pkpmp.kinematics import ClosedFormKinematics
    from pkpmp.pmp import PMPConfig
    from pkpmp.sim.plant import MujocoPlant

    robot = load_robot("stewart_sim")
    cf = ClosedFormKinematics(robot)
    home = robot.home_pose
    surface = home[2] + 0.01 + 0.003  # 3 mm above the tool sphere's top
    plant = MujocoPlant(robot, obstacles=(((0.0, 0.0, surface + 0.05), (0.2, 0.2, 0.05)),))
    target = home.copy()
    target[2] = home[2] + 0.003 + 0.0005  # 0.5 mm beyond the surface
    cfg = PMPConfig(K=100.0, duration=3.0, tau=1.0, B_Q=0.02, wrench_admittance=2e-4, environment_stiffness=3.2e5)
    pressing = []

    def wrench(k, pose):
        w = plant.task_wrench()
        pressing.append(-w[2])
        return torch.as_tensor(w)[None]

    with (
        FakeDrives(robot, channel="contact", plant=plant) as drives,
        Streamer(robot, channel="contact", drives=drives) as s,
    ):
        res, _ = run_pmp_on_bus(cf, cf.q_a(torch.as_tensor(target)[None]), torch.as_tensor(home), cfg, s, wrench=wrench)
    assert res.status == ("ok",)
    last = np.array(pressing[-100:])
    assert last.max() - last.min() < 0.01 * last.mean()
    pressed = -plant.task_wrench()[2]  # what the tool presses on the surface [N]
    from pkpmp.kinematics.casadi_fk import solve_fk

    z_legs = solve_fk(robot, res.q_a[-1, 0].numpy()).pose[2]
    predicted = (1 - cfg.B_Q) * cfg.K * (target[2] - z_legs) / cfg.wrench_admittance
    assert pressed > 100.0 and pressed == pytest.approx(predicted, rel=0.02)
    assert plant.tracker_pose()[2] < target[2] - 0.0004  # stopped at the surface, not at the target


def test_a_revolute_triple_s_start_values_become_the_merged_ball_joint_s():
    """The exported Stewart platform's virtual yaw, pitch, roll revolutes meet in a point and re-import as one ball
    joint: the ball's start value (merged_start) puts the platform where the three revolutes' values put it."""
    from pathlib import Path

    from pkpmp.mechanism.spherical import merge_sphericals, merged_start
    from pkpmp.robot.block import start_configuration
    from pkpmp.robot.mjcf import read_mjcf

    src = read_mjcf(Path("s.xml"), export_mjcf(load_robot("stewart_sim")).text)
    model = pin.buildModelFromXML(src.urdf_text)
    group = ("pose_yaw", "pose_pitch", "pose_roll")
    start = {"pose_z": 0.4, "pose_yaw": 0.3, "pose_pitch": -0.2, "pose_roll": 0.25}
    merged, _ = merge_sphericals(model, [group])
    values = merged_start(model, [group], start)
    assert set(values) == {"pose_z", "pose_roll"} and isinstance(values["pose_roll"], tuple)
    placements = []
    for m, v in ((model, start), (merged, values)):
        d = m.createData()
        pin.framesForwardKinematics(m, d, start_configuration(m, v, ()))
        placements.append(d.oMf[m.getFrameId("platform")])
    assert np.abs((placements[0].inverse() * placements[1]).toActionMatrix() - np.eye(6)).max() < 1e-12


def test_a_payload_sags_the_platform_as_the_servos_stiffness_predicts():
    """10 kg on the tool: the sensor reads its weight, and the platform sinks by what the servos' stiffness mapped
    through pkpmp's J_inv predicts, (J_inv^T diag(kp) J_inv)^-1 w (within 5 %: the closures' own softness and the
    legs' weight shift are the rest)."""
    from pkpmp.kinematics import PinocchioKinematics
    from pkpmp.sim.plant import MujocoPlant

    robot = load_robot("stewart_sim")
    plants = [MujocoPlant(robot, payload=m) for m in (0.0, 10.0)]
    for p in plants:
        p.settle_at(robot.home_q_a)
    assert plants[1].task_wrench()[2] - plants[0].task_wrench()[2] == pytest.approx(-10.0 * 9.81, rel=1e-3)
    sag = plants[1].tracker_pose() - plants[0].tracker_pose()
    kp = plants[0].model.actuator_gainprm[:, 0]
    _, J_inv = PinocchioKinematics(robot).q_a_and_J_inv(torch.as_tensor(robot.home_pose)[None])
    J = J_inv[0].numpy()
    predicted = np.linalg.solve(J.T @ np.diag(kp) @ J, [0.0, 0.0, -10.0 * 9.81, 0.0, 0.0, 0.0])
    assert sag[2] == pytest.approx(predicted[2], rel=0.05) and sag[2] < -1e-4
    assert any("payload 10 kg" in n for n in plants[1].export.notes)
    with pytest.raises(ConfigError, match="payload"):
        MujocoPlant(robot, payload=float("nan"))
    with pytest.raises(ConfigError, match="half sizes"):
        MujocoPlant(robot, obstacles=(((0.0, 0.0, 0.5), (0.1, 0.0, 0.1)),))


@pytest.mark.slow  # a 6 s move onto the plant
def test_an_obstacle_in_the_path_stops_the_stream_on_the_following_error(tmp_path, capsys):
    """``move --bus --plant mujoco --obstacle``: a rigid box 8 mm above the tool's top, the move 14 mm up: the tool
    meets it, the servos press, the legs fall behind their set-points beyond the following limit and the host
    quick-stops; the command says so, shows the contact force, and exits 1."""
    args = ["move", "stewart_sim", "--target-pose", "0.01", "0.02", "0.47", "3", "-2", "5", "--bus", "--plant",
            "mujoco", "--out", str(tmp_path), "--obstacle", "0", "0", "0.524", "0.2", "0.2", "0.05"]  # fmt: skip
    assert main(args) == 1
    out = capsys.readouterr().out
    assert "quick stop" in out and "the stream stopped before the end" in out
    force = [line for line in out.splitlines() if line.startswith("plant: tool sensor")][0]
    assert float(force.split("force ")[1].split()[2]) < -50.0  # the box pushes the tool down, tens of N
    assert main(["move", "stewart_sim", "--target-pose", "0", "0", "0.46", "0", "0", "0", "--out", str(tmp_path),
                 "--force", "--payload", "3"]) == 2  # fmt: skip
    assert "add --bus" in capsys.readouterr().err


def test_the_descriptions_collision_geometry_exports_and_touches_obstacles_only(tmp_path):
    """A five-bar whose cranks carry <collision> spheres and whose base carries a box: each becomes a MuJoCo geom at the
    placement Pinocchio's GeometryModel gives it at home (1e-12 m); an obstacle through one sphere makes a contact
    with it, and the robot's geoms never touch each other."""
    import probes

    from pkpmp.robot.collision import read_collision_geometry

    sphere = '<collision><origin xyz="0.1 0 0"/><geometry><sphere radius="0.02"/></geometry></collision>'
    box = '<collision><origin xyz="0 0 -0.03"/><geometry><box size="0.02 0.04 0.02"/></geometry></collision>'
    urdf, yaml = probes.five_bar_urdf(collisions={"crank1": sphere, "crank2": sphere, "base": box})
    (tmp_path / "fb.yaml").write_text(yaml)
    (tmp_path / "fb.urdf").write_text(urdf)
    robot = load_robot(tmp_path / "fb.urdf", home={k: float(v) for k, v in probes.FIVE_BAR_HOME.items()})
    geometry = read_collision_geometry(robot.model, robot.urdf_xml, robot.source)
    gdata = pin.GeometryData(geometry.model)
    pin.updateGeometryPlacements(robot.model, robot.model.createData(), geometry.model, gdata, robot.home_q)
    export = export_mjcf(robot, gravity=False)
    assert any("collision geometry on base, crank1, crank2" in n for n in export.notes), export.notes
    model = mujoco.MjModel.from_xml_string(export.text)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    assert data.ncon == 0  # the cranks' spheres overlap the base box at home: the robot does not collide with itself
    for k, o in enumerate(geometry.model.geometryObjects):
        g = model.geom(f"collision_{k}_{o.name}").id
        assert np.abs(data.geom_xpos[g] - gdata.oMg[k].translation).max() < 1e-12
        assert np.abs(data.geom_xmat[g].reshape(3, 3) - gdata.oMg[k].rotation).max() < 1e-12
    on_crank1 = [o.parentJoint for o in geometry.model.geometryObjects].index(robot.model.getJointId("mot1"))
    centre = gdata.oMg[on_crank1].translation
    touching = export_mjcf(robot, gravity=False, obstacles=((tuple(centre + [0.0, 0.0, 0.025]), (0.01, 0.01, 0.01)),))
    model = mujoco.MjModel.from_xml_string(touching.text)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    pairs = {tuple(sorted((model.geom(c.geom1).name, model.geom(c.geom2).name))) for c in data.contact}
    assert len(pairs) == 1 and "obstacle0" in next(iter(pairs)) and "crank1" in str(pairs), pairs


@pytest.mark.slow  # a 6 s move onto the plant each
@pytest.mark.parametrize(
    "robot, target",
    [("delta_rotary", ["0.05", "-0.03", "-0.75"]), ("five_bar", ["0.01", "-0.21"]),
     pytest.param("gepetto/robot_delta", ["0.002", "-0.041"], marks=needs_external)],
)  # fmt: skip
def test_move_over_the_bus_onto_the_plant_on_other_kinds_of_robot(robot, target, tmp_path, capsys):
    """The issue's move on a rotary Delta, a planar five-bar and an imported Gepetto robot: every set-point acked,
    the tracker ends within 0.1 mm of the target (the sag under gravity: tens of um)."""
    spec = str(GEPETTO.parent / robot / "robot.urdf") if robot.startswith("gepetto/") else robot
    assert main(["move", spec, "--target-pose", *target, "--bus", "--plant", "mujoco", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "lost 0, not sent 0" in out and "plant: of which gravity" in out
    diff = [line for line in out.splitlines() if line.startswith("plant: difference")][0].split()[2:]
    assert max(abs(float(v)) for v in diff[1::2]) < 0.1, diff  # mm
