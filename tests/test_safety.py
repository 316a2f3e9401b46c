"""Safety limits against independent references: the closed form against Pinocchio's joint values and bodies,
capsule distances against a brute-force segment distance and coal, gradients against central differences, the
PMP fields' guarantees (every margin >= 0 at every step, ``limited`` naming the constraint, unaffected far from
limits), bad limits refused in one line."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
import torch
from conftest import GEPETTO, needs_external

from pkpmp.errors import LimitError, RobotDescriptionError
from pkpmp.kinematics.arrays import NumpyOps
from pkpmp.kinematics.capsules import coal_capsule_distance, segment_distance
from pkpmp.kinematics.geometric import geometric_schema
from pkpmp.kinematics.safety import SafetyModel, path_violation, poses_of_path, safety_model
from pkpmp.paper import TABLE1_TARGET, TABLE2_TARGETS
from pkpmp.pmp import PMPConfig, run_pmp
from pkpmp.robot.loader import load_robot


@pytest.fixture(scope="module")
def stewart():
    return load_robot("stewart_sim")


@pytest.fixture(scope="module")
def models(stewart):
    return SafetyModel(stewart), SafetyModel(stewart, path="pinocchio")


def _random_poses(robot, n, scale, seed=0):
    rng = np.random.default_rng(seed)
    return robot.home_pose + rng.uniform(-1, 1, (n, robot.n_pose)) * scale


def test_brute_force_segment_distance_and_coal_agree_with_the_batched_formula():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(300, 2, 3)), rng.normal(size=(300, 2, 3))
    a[:20, 1] = a[:20, 0]  # points
    b[20:40, 1] = b[20:40, 0] + 1e-3 * (a[20:40, 1] - a[20:40, 0])  # short, nearly parallel
    d = segment_distance(*(torch.as_tensor(x) for x in (a[:, 0], a[:, 1], b[:, 0], b[:, 1]))).numpy()
    d_np = segment_distance(a[:, 0], a[:, 1], b[:, 0], b[:, 1], NumpyOps)
    s = np.linspace(0, 1, 1001)
    for k in range(0, 300, 11):
        pa = a[k, 0] + s[:, None] * (a[k, 1] - a[k, 0])
        pb = b[k, 0] + s[:, None] * (b[k, 1] - b[k, 0])
        brute = np.linalg.norm(pa[:, None] - pb[None, ::4], axis=-1).min()  # sampled: never below the true distance
        assert d[k] <= brute + 1e-12 and brute - d[k] < 5e-3 * max(1.0, np.linalg.norm(b[k, 1] - b[k, 0]))
    np.testing.assert_allclose(d_np, d, atol=1e-15)
    clear = d - 0.03
    ref = coal_capsule_distance(a, 0.01, b, 0.02)
    apart = clear > 1e-9
    np.testing.assert_allclose(ref[apart], clear[apart], atol=1e-12)


def test_closed_form_passive_angles_cones_clearances_match_pinocchio(stewart, models):
    closed, pinocchio = models
    assert closed.path == "closed_form" and pinocchio.path == "pinocchio"
    T = _random_poses(stewart, 25, np.array([0.05, 0.05, 0.04, 0.3, 0.3, 0.3]))
    mc = closed.margins(torch.as_tensor(T)).numpy()
    mp = pinocchio.margins(torch.as_tensor(T)).numpy()
    names = [c.name for c in pinocchio.constraints]
    shared = [(k, names.index(c.name)) for k, c in enumerate(closed.constraints) if c.name in names]
    kinds = {closed.constraints[k].kind for k, _ in shared}
    assert {"joint", "stroke", "ball", "singularity"} <= kinds
    for k, j in shared:  # universal-joint angles (Paden-Kahan) = Pinocchio's joint values, tilts, strokes, J_inv
        np.testing.assert_allclose(mc[:, k], mp[:, j], atol=1e-11, err_msg=closed.constraints[k].name)
    # a leg's capsule (pivot -> anchor) is the cylinder and the rod bodies of the Pinocchio model together
    for k, c in enumerate(closed.constraints):
        if c.kind == "collision" and "platform" not in c.name:
            a, b = c.name.split()[1].split("-")
            rows = [j for j, n in enumerate(names) if n.startswith("clearance") and f"{a}_" in n and f"{b}_" in n]
            np.testing.assert_allclose(mc[:, k], mp[:, rows].min(1), atol=1e-11)


def test_torch_and_numpy_margins_are_the_same_function(stewart, models):
    closed, _ = models
    T = _random_poses(stewart, 40, np.array([0.05, 0.05, 0.04, 0.3, 0.3, 0.3]), seed=5)
    torch_path = closed._impl.margins(torch.as_tensor(T)).numpy()
    numpy_path = closed._impl.margins(T, NumpyOps)
    np.testing.assert_allclose(numpy_path, torch_path, atol=1e-13)


def test_the_issues_numbers_sixty_degrees_and_table_targets(stewart):
    model = safety_model(stewart)
    T = torch.tensor([[0, 0, 0.45, 0, math.radians(a), 0] for a in (0.0, 30.0, 60.0)], dtype=torch.float64)
    m = model.margins(T).numpy()
    cone = [k for k, c in enumerate(model.constraints) if c.kind == "ball"]
    tilt = np.degrees(np.array([[model.constraints[k].value(x[k]) for k in cone] for x in m])).max(1)
    assert tilt[0] < 1.0 and abs(tilt[1] - 32.9) < 0.1 and abs(tilt[2] - 68.6) < 0.1  # the issue's 69 deg
    assert (m[:2] >= 0).all() and not (m[2] >= 0).all()
    sps6 = load_robot("sps6_prototype")
    targets = torch.tensor([*TABLE2_TARGETS, TABLE1_TARGET], dtype=torch.float64)
    assert (safety_model(sps6).margins(targets) >= 0).all(), "every paper target is inside the limits"


def test_margin_jacobian_and_field_gradient_against_central_differences(stewart, models):
    closed, pinocchio = models
    T = torch.as_tensor(_random_poses(stewart, 3, np.array([0.02, 0.02, 0.02, 0.1, 0.1, 0.1]), seed=2))
    _, G_forward = closed.margins_and_jacobian(T, method="forward")  # exact (forward-mode AD)
    _, G_diff = closed.margins_and_jacobian(T)
    np.testing.assert_allclose(G_diff.numpy(), G_forward.numpy(), atol=2e-7)
    # near the cone: the barrier is active and its gradient is the chain rule on G
    near = torch.tensor([[0.0, 0.0, 0.45, 0.0, math.radians(40.0), 0.0]], dtype=torch.float64)
    assert float(closed.potential(near)) > 0
    g = closed.potential_gradient(near)[0].numpy()
    h = 1e-6
    fd = np.array([
        float(closed.potential(near + h * torch.eye(6, dtype=torch.float64)[k])
              - closed.potential(near - h * torch.eye(6, dtype=torch.float64)[k])) / (2 * h)
        for k in range(6)
    ])  # fmt: skip
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())
    _, Gp = pinocchio.margins_and_jacobian(near)
    names = [c.name for c in pinocchio.constraints]
    k_cf = [k for k, c in enumerate(closed.constraints) if c.kind == "ball"]
    k_p = [names.index(closed.constraints[k].name) for k in k_cf]
    _, Gc = closed.margins_and_jacobian(near, method="forward")
    np.testing.assert_allclose(Gp[0, k_p].numpy(), Gc[0, k_cf].numpy(), atol=1e-6)


def test_far_from_limits_the_run_is_the_run_without_limits(stewart):
    schema = geometric_schema(stewart)
    T = torch.tensor([0.01, 0.0, 0.46, 0.0, math.radians(5.0), 0.0], dtype=torch.float64)
    cfg = PMPConfig(duration=2.0)
    with_limits = run_pmp(schema, target_pose=T, cfg=cfg, safety=safety_model(stewart))
    without = run_pmp(schema, target_pose=T, cfg=cfg)
    assert with_limits.status == ("ok",) and without.status == ("ok",)
    assert float((with_limits.pose - without.pose).abs().max()) < 1e-12


@pytest.mark.parametrize(
    ("target", "kind"),
    [
        ((0.0, 0.0, 0.45, 0.0, 60.0, 0.0), "ball"),  # the issue's tilt: a ball joint's cone
        ((0.0, 0.0, 0.30, 0.0, 0.0, 0.0), "stroke"),  # below the shortest legs
    ],
)
@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_a_target_beyond_a_limit_ends_limited_with_every_margin_kept(stewart, target, kind):
    model = safety_model(stewart)
    T = np.array(target, dtype=float)
    T[3:] = np.radians(T[3:])
    schema = geometric_schema(stewart)
    q_t = schema.q_a(torch.as_tensor(T)).numpy()
    q_t = np.clip(q_t, stewart.stroke_lower, stewart.stroke_upper)  # a target inside the strokes
    res = run_pmp(schema, torch.as_tensor(q_t), cfg=PMPConfig(duration=1.6, tau=1.0), safety=model)
    assert res.status[0].startswith("limited: ")
    worst = model.worst(model.margins(res.pose[-1].double())[0].numpy())[0]
    assert worst.kind == kind and worst.name in res.status[0]
    margins = model.margins(res.pose[:, 0].double()).numpy()
    assert (margins >= 0).all(), "a margin went negative along the run"


def test_path_check_names_the_first_violation_and_forward_kinematics_of_the_path(stewart):
    schema = geometric_schema(stewart)
    T = np.linspace(stewart.home_pose, stewart.home_pose + np.array([0, 0, -0.01, 0, 1.0, 0]), 200)
    q = schema.q_a(torch.as_tensor(T)).numpy()
    np.testing.assert_allclose(poses_of_path(stewart, q), T, atol=1e-9)
    why = path_violation(stewart, q, 0.004)
    assert why is not None and "ball cone" in why and "step" in why
    assert path_violation(stewart, q[:20], 0.004) is None
    fast = path_violation(stewart, q[::20], 0.0001)
    assert fast is not None and "velocity" in fast


def test_start_pose_beyond_a_limit_is_refused(stewart):
    schema = geometric_schema(stewart)
    start = torch.tensor([0.0, 0.0, 0.45, 0.0, math.radians(60.0), 0.0], dtype=torch.float64)
    with pytest.raises(LimitError, match="start pose violates a limit: leg. ball cone"):
        run_pmp(schema, schema.q_a(start), pose0=start, safety=safety_model(stewart))


def _with_limits(block: str) -> str:
    text = load_robot("stewart_sim").urdf_xml
    start, end = text.index("    <limits"), text.index("</limits>") + len("</limits>")
    return text[:start] + block + text[end:]


@pytest.mark.parametrize(
    ("block", "message"),
    [
        ('<limits><ball cone="-0.1"/></limits>', "cone='-0.1'.*finite number > 0"),
        ('<limits><ball cone="nan"/></limits>', "cone='nan'.*finite"),
        ('<limits><ball cone="4"/></limits>', r"must be in \(0, pi\)"),
        ('<limits><joint name="leg1_u1" min="0.3" max="-0.3"/></limits>', "min 0.3 must be below max -0.3"),
        ('<limits><joint name="leg1_u7" min="-1" max="1"/></limits>', "not a passive revolute or prismatic joint"),
        ('<limits><drive velocity="inf"/></limits>', "velocity='inf'"),
        ("<limits><cone/></limits>", "unknown element <cone>"),
        ('<limits><collision radius="0.01" clear="1"/></limits>', "unknown attribute 'clear'"),
        ('<limits><payload mass="1" com="0 0"/></limits>', "three finite numbers"),
    ],
)
def test_bad_limits_are_refused_in_one_line(block, message):
    from pkpmp.robot.block import parse_robot

    with pytest.raises(RobotDescriptionError, match=message) as e:
        parse_robot(_with_limits(block), "bad.urdf")
    assert "\n" not in str(e.value)


def test_a_home_beyond_a_limit_is_refused_with_the_values():
    from pkpmp.robot.block import parse_robot

    robot = parse_robot(_with_limits('<limits><joint name="leg2_u1" min="0.1" max="0.5"/></limits>'), "tight.urdf")
    with pytest.raises(LimitError, match=r"home pose violates its limits: leg2_u1 lower 0.00 deg < limit 5.73 deg"):
        SafetyModel(robot)


def test_placeholder_ranges_are_reported_not_trusted():
    """The five-bar example without the ranges its block states: its URDF's +-pi placeholders are reported, not
    trusted; with them (as shipped) every passive joint is limited, with the stated source."""
    import re as regex

    from pkpmp.robot.block import parse_robot
    from pkpmp.robot.examples import example_urdf

    text = regex.sub(
        r'\s*<joint name="[^"]+" min="[^"]+" max="[^"]+" source="pkpmp example[^"]*"/>', "", example_urdf("five_bar")
    )
    robot = parse_robot(text.replace("<limits>\n    </limits>", ""), source="test")
    assert any("placeholder" in n for n in robot.limits.notes)
    assert all(not j.limited for j in robot.limits.joints)
    assert "placeholder" in SafetyModel(robot).summary()
    shipped = load_robot("five_bar")
    assert all(j.limited and j.source.startswith("pkpmp example: its range") for j in shipped.limits.joints)


# --- the commands ----------------------------------------------------------------------------------------------


def _cli(capsys, *args) -> tuple[int, str, str]:
    from pkpmp.cli import main

    try:
        rc = main([str(a) for a in args])
    except SystemExit as e:  # argparse
        rc = e.code
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.mark.slow  # the whole command twice; the limited run itself is tested above, in the fast suite
def test_move_to_the_sixty_degree_tilt_ends_limited_inside_every_limit(capsys, tmp_path, stewart):
    rc, out, err = _cli(
        capsys, "move", "stewart_sim", "--target-pose", "0", "0", "0.45", "0", "60", "0", "--duration", "1.6",
        "--tau", "1.0", "--bus", "--out", tmp_path,
    )  # fmt: skip
    assert rc == 1, err
    assert "the target is beyond a limit (leg1 ball cone 68.58 deg > limit 45.00 deg)" in out
    assert re.search(r"status limited: leg\d ball cone 44\.9\d deg <= limit 45\.00 deg", out), out
    z = np.load(tmp_path / "trajectory.npz")
    margins = safety_model(stewart).margins(torch.as_tensor(z["pose"][:, 0])).numpy()
    assert (margins >= 0).all()
    assert "bus: not streamed" in out


@pytest.mark.slow  # two whole commands; the same property of run_pmp is tested above, in the fast suite
def test_move_far_from_the_limits_is_the_move_without_them(capsys, tmp_path):
    args = ("move", "stewart_sim", "--target-pose", "0.01", "0", "0.46", "0", "5", "0", "--duration", "2")
    rc, out, _ = _cli(capsys, *args, "--out", tmp_path / "on")
    assert rc == 0 and "status ok" in out and "constraints held at every step" in out
    rc, out, _ = _cli(capsys, *args, "--no-limits", "--out", tmp_path / "off")
    assert rc == 0 and "limits: off" in out
    on, off = (np.load(tmp_path / d / "trajectory.npz")["pose"] for d in ("on", "off"))
    assert np.abs(on - off).max() < 1e-12


def test_stream_refuses_a_trajectory_beyond_a_limit_before_anything_is_sent(capsys, tmp_path):
    out_dir = tmp_path / "tilt"
    rc, _, _ = _cli(capsys, "move", "stewart_sim", "--target-pose", "0", "0", "0.45", "0", "60", "0", "--no-limits",
                    "--duration", "2", "--out", out_dir)  # fmt: skip
    assert rc == 0
    rc, out, err = _cli(capsys, "stream", "stewart_sim", out_dir / "trajectory.npz")
    assert rc == 2 and "streaming" not in out
    assert re.search(r"trajectory refused before the first set-point: step \d+ \(t = [\d.]+ s\): leg\d ball cone", err)


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_stream_approaches_a_trajectory_that_starts_away_from_the_parked_drives(capsys, tmp_path, stewart):
    """The fake drives power up at home; a trajectory from an offset pose is refused without --approach (nothing
    streamed), and streamed after a checked approach with it."""
    schema = geometric_schema(stewart)
    start = torch.as_tensor(stewart.home_pose).clone()
    start[1] += 0.01
    res = run_pmp(schema, target_pose=stewart.home_pose, pose0=start, cfg=PMPConfig(duration=1.0, tau=0.6))
    q = res.q_a[:, 0].numpy()
    csv = tmp_path / "from_offset.csv"
    rows = ["t," + ",".join(f"q{i + 1}" for i in range(6))]
    rows += [f"{k * 0.004:.3f}," + ",".join(f"{v:.9f}" for v in row) for k, row in enumerate(q)]
    csv.write_text("\n".join(rows) + "\n")
    rc, out, err = _cli(capsys, "stream", "stewart_sim", csv)
    assert rc == 2 and "move there first, or stream with approach (--approach)" in err
    rc, out, err = _cli(capsys, "stream", "stewart_sim", csv, "--approach")
    assert rc == 0, err
    steps = int(re.search(r"bus: approach: (\d+) steps", out).group(1))
    assert (
        steps > 0
        and f"({steps + len(q)} steps x 6 axes): sent {6 * (steps + len(q))}, acked {6 * (steps + len(q))}" in out
    )


def test_check_prints_every_limit_with_its_source_and_workspace_margins(capsys):
    rc, out, _ = _cli(capsys, "check", "stewart_sim", "--poses", "5")
    assert rc == 0
    assert "leg1 ball cone" in out and "assumed for a lab hexapod" in out and "URDF <limit>" in out
    assert re.search(r"worst ball\s+over \d+ workspace poses: leg\d ball cone", out)
    assert "drive leg1_actuator" in out and "payload 10 kg" in out


def test_workspace_writes_its_pictures_and_reports_the_safe_volume(capsys, tmp_path):
    rc, out, _ = _cli(capsys, "workspace", "stewart_sim", "--samples", "3000", "--grid", "15", "--out", tmp_path)
    assert rc == 0
    assert re.search(r"safe\s+\d+\.\d % of the sampled box", out) and "position   safe volume" in out
    assert "limiting   " in out and "rotation   safe roll-pitch area" in out
    assert (tmp_path / "workspace.png").stat().st_size > 10_000
    z = np.load(tmp_path / "workspace.npz")
    assert z["labels"].shape == (3000,) and z["grid_labels"].shape == (15, 15, 15) and "ball" in z["kinds"]
    # the home pose (grid centre) is safe; the widened box is not all safe
    assert z["grid_labels"][7, 7, 7] == 0 and (z["labels"] != 0).any()


@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_the_one_robot_loop_and_the_batched_loop_respect_the_limits_alike(stewart):
    schema = geometric_schema(stewart)
    model = safety_model(stewart)
    T = torch.tensor([0.0, 0.0, 0.45, 0.0, math.radians(60.0), 0.0], dtype=torch.float64)
    cfg = PMPConfig(duration=1.2, tau=1.0)
    one = run_pmp(schema, target_pose=T, cfg=cfg, safety=model)  # one robot: the numpy loop
    two = run_pmp(schema, target_pose=T.expand(2, 6), cfg=cfg, safety=model)  # the batched loop
    assert one.status[0] == two.status[0] == two.status[1]
    assert one.status[0].startswith("limited: ")
    assert float((one.pose[:, 0] - two.pose[:, 0]).abs().max()) < 1e-9


# --- the description's own collision geometry ---------------------------------------------------------------


def _five_bar_with(tmp_path, name, collisions):
    import probes

    urdf, yaml = probes.five_bar_urdf(collisions=collisions)
    (tmp_path / f"{name}.yaml").write_text(yaml)
    (tmp_path / f"{name}.urdf").write_text(urdf)
    home = {k: float(v) for k, v in probes.FIVE_BAR_HOME.items()}
    return load_robot(tmp_path / f"{name}.urdf", home=home)


SPHERE = '<collision><origin xyz="0.1 0 0"/><geometry><sphere radius="0.02"/></geometry></collision>'


def test_the_descriptions_collision_spheres_give_the_analytic_clearances(tmp_path):
    """Spheres at both elbows (the description's <collision>): the crank-crank clearance equals the centre
    distance minus both radii, and a sphere against a generated rod capsule equals the segment distance minus
    both radii (numpy, not coal); the other bodies keep their capsules."""
    robot = _five_bar_with(tmp_path, "spheres", {"crank1": SPHERE, "crank2": SPHERE})
    model = safety_model(robot)
    assert model.path == "pinocchio" and model.described_links == ("crank1", "crank2")
    assert "collision geometry: the description's <collision> on crank1, crank2" in model.summary()
    names = [c.name for c in model.constraints]
    cc, cr = names.index("clearance crank1-crank2"), names.index("clearance crank1-rod2")
    impl, m = model._impl, robot.model
    elbow = np.array([0.1, 0.0, 0.0])
    rng = np.random.default_rng(3)
    poses = robot.home_pose + rng.uniform(-0.02, 0.02, (5, robot.n_pose))
    margins = model.margins(torch.as_tensor(poses)).numpy()
    clearance = robot.limits.collision.clearance
    for T, row in zip(poses, margins):
        q = impl.assemble(T)
        impl.mech.update(q)
        d = impl.kin.data
        c1, c2 = (d.oMi[m.getJointId(j)].act(elbow) for j in ("mot1", "mot2"))
        assert row[cc] == pytest.approx(np.linalg.norm(c1 - c2) - 0.04 - clearance, abs=1e-9)
        rod = [c for c in impl.capsules if c[0] == m.getJointId("elbow2")]
        segs = impl._segments(d)[[impl.capsules.index(c) for c in rod]]
        gaps = [segment_distance(c1[None], c1[None], s[0][None], s[1][None], NumpyOps)[0] for s in segs]
        assert row[cr] == pytest.approx(min(gaps) - 0.02 - robot.limits.collision.radius - clearance, abs=1e-7)


def test_a_collision_mesh_loads_where_it_is_found_and_is_noted_where_not(tmp_path):
    """A mesh cube beside the file gives the clearances of the same <box>; a mesh that is not there is noted
    (check prints it) and the link gets generated capsules."""
    import probes

    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "cube.stl").write_text(probes.box_stl(0.01))
    at = '<origin xyz="0 0 -0.03"/>'
    box = _five_bar_with(
        tmp_path, "box", {"base": f'<collision>{at}<geometry><box size="0.02 0.02 0.02"/></geometry></collision>'}
    )
    mesh = _five_bar_with(
        tmp_path,
        "mesh",
        {"base": f'<collision>{at}<geometry><mesh filename="package://probe/meshes/cube.stl"/></geometry></collision>'},
    )
    poses = box.home_pose + np.random.default_rng(4).uniform(-0.02, 0.02, (4, box.n_pose))
    mb, mm = (safety_model(r).margins(torch.as_tensor(poses)).numpy() for r in (box, mesh))
    assert safety_model(mesh).described_links == ("base",)
    assert np.abs(mb - mm).max() < 1e-6
    missing = _five_bar_with(
        tmp_path,
        "missing",
        {
            "base": '<collision><geometry><mesh filename="package://probe/meshes/none.stl"/></geometry></collision>',
            "crank1": SPHERE,
        },
    )
    model = safety_model(missing)
    assert model.described_links == ("crank1",)
    assert "note: 1 collision mesh(es) not found near" in model.summary()
    assert "base (package://probe/meshes/none.stl); generated capsules are used for those links" in model.summary()
    assert not any(c[0] == missing.model.getJointId("mot1") for c in model._impl.capsules)
    assert any(c[0] == 0 for c in model._impl.capsules)  # the base keeps generated capsules


@needs_external
def test_a_third_party_file_without_its_meshes_says_so_and_keeps_capsules():
    robot = load_robot(GEPETTO / "robot_delta" / "robot.urdf")
    model = safety_model(robot)
    assert model.described_links == () and len(model.collision_notes) == 1
    assert model.collision_notes[0].startswith("9 collision mesh(es) not found near ")
    assert any(c.kind == "collision" for c in model.constraints)
