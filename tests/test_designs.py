"""Design generators: bundled files equal the generator, geometry as in DESIGN.md, any design loads."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import ROBOTS, ROOT
from tolerances import FLOAT64

from pkpmp import load_robot
from pkpmp.errors import RobotDescriptionError
from pkpmp.kinematics import ClosedFormKinematics, sample_workspace, stroke_violations
from pkpmp.kinematics.crosscheck import cross_check
from pkpmp.kinematics.legs import leg_geometry
from pkpmp.robot import designs, examples, parse_robot


@pytest.mark.parametrize("name", ROBOTS)
def test_committed_file_equals_generator_and_is_what_load_robot_reads(name):
    committed = (ROOT / "urdf" / f"{name}.urdf").read_text()
    assert committed == designs.bundled_urdf(name), (
        f"urdf/{name}.urdf differs from the generator: run "
        "python -c \"from pkpmp.robot.designs import write_bundled; write_bundled('urdf', force=True)\""
    )
    # load_robot("<name>") reads the shipped file (pkpmp.urdf), not the generator
    assert load_robot(name).urdf_xml == committed
    assert load_robot(name).geometry_hash == load_robot(ROOT / "urdf" / f"{name}.urdf").geometry_hash


@pytest.mark.parametrize("name", list(examples.EXAMPLES))
@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_committed_example_equals_generator_and_loads_by_name(name):
    committed = (ROOT / "urdf" / "examples" / f"{name}.urdf").read_text()
    assert committed == examples.example_urdf(name), (
        f"urdf/examples/{name}.urdf differs from the generator: run "
        "python -c \"from pkpmp.robot.examples import write_examples; write_examples('urdf/examples', force=True)\""
    )
    assert load_robot(name).urdf_xml == committed


def test_the_removed_example_names_point_to_their_kind():
    for old, new in examples.RENAMED.items():
        with pytest.raises(RobotDescriptionError, match=rf"{old!r} was an example made from a Gepetto file .* {new!r}"):
            load_robot(old)


def _polar(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    r = np.hypot(points[:, 0], points[:, 1])
    a = np.degrees(np.arctan2(points[:, 1], points[:, 0])) % 360.0
    return r, a


@pytest.mark.parametrize(
    "name, r_base, a_base, r_plat, a_plat, home_z",
    [
        (
            "stewart_sim",
            0.225,
            [7.5, 112.5, 127.5, 232.5, 247.5, 352.5],
            0.175,
            [52.5, 67.5, 172.5, 187.5, 292.5, 307.5],
            0.456,
        ),
        ("sps6_prototype", 0.300, [0, 60, 120, 180, 240, 300], 0.275, [15, 45, 135, 165, 255, 285], 1.23887723),
    ],
)
def test_stewart_geometry_as_in_design_doc(name, r_base, a_base, r_plat, a_plat, home_z):
    """Read back from the Pinocchio model: radii, angles, pairing (leg i), home height."""
    robot = load_robot(ROOT / "urdf" / f"{name}.urdf")
    geo = [leg_geometry(robot, leg) for leg in robot.legs]
    rb, ab = _polar(np.array([g.pivot for g in geo]))
    rp, ap = _polar(np.array([g.anchor for g in geo]))
    np.testing.assert_allclose(rb, r_base, atol=1e-12)
    np.testing.assert_allclose(rp, r_plat, atol=1e-12)
    np.testing.assert_allclose(ab, a_base, atol=1e-9)
    np.testing.assert_allclose(ap, a_plat, atol=1e-9)
    assert robot.home_pose[2] == home_z
    np.testing.assert_array_equal(np.array([g.pivot[2] for g in geo]), 0.0)


def test_stewart_sim_pairs_each_base_pivot_with_nearest_platform_anchor():
    robot = load_robot("stewart_sim")
    geo = [leg_geometry(robot, leg) for leg in robot.legs]
    _, ab = _polar(np.array([g.pivot for g in geo]))
    _, ap = _polar(np.array([g.anchor for g in geo]))
    for b, p in zip(ab, ap):
        gaps = np.abs((ap - b + 180) % 360 - 180)
        assert abs((p - b + 180) % 360 - 180) == gaps.min() == 45.0


def test_delta_kr3_legs_geometry():
    robot = load_robot("delta_kr3_legs")
    geo = [leg_geometry(robot, leg) for leg in robot.legs]
    rb, _ = _polar(np.array([g.pivot for g in geo]))
    rp, _ = _polar(np.array([g.anchor for g in geo]))
    np.testing.assert_allclose(rb, 0.280, atol=1e-12)
    np.testing.assert_allclose(rp, 0.080, atol=1e-12)
    np.testing.assert_allclose(robot.stroke_lower, 0.520)
    np.testing.assert_allclose(robot.stroke_upper, 0.640)


def test_delta_rotary_geometry():
    d = designs.BUNDLED["delta_rotary"]()
    robot = load_robot("delta_rotary")
    for g in (leg_geometry(robot, leg) for leg in robot.legs):
        assert g.kind == "rotary"
        np.testing.assert_allclose(np.linalg.norm(g.arm), d.arm_length, atol=1e-12)
        np.testing.assert_allclose(g.forearm, d.forearm_length, atol=1e-12)
        np.testing.assert_allclose(np.hypot(*g.pivot[:2]), d.base_radius, atol=1e-12)


@pytest.mark.parametrize("name", ROBOTS)
def test_workspace_lies_inside_the_stroke(name):
    robot = load_robot(name)
    poses = sample_workspace(robot, 20000, seed=99)
    q = ClosedFormKinematics(robot).q_a(torch.as_tensor(poses)).numpy()
    assert stroke_violations(robot, q) == []


def test_generator_accepts_any_anchor_layout():
    """A 6-6 platform with unequal, irregular angles loads and passes the cross-check."""
    rng = np.random.default_rng(5)
    base = tuple(float(a) for a in np.sort(rng.uniform(0, 360, 6)))
    plat = tuple(float(a) for a in np.sort(rng.uniform(0, 360, 6)))
    d = designs.LinearLegDesign(
        name="irregular",
        comment="test",
        base_radius=0.4,
        base_angles_deg=base,
        platform_radius=0.2,
        platform_angles_deg=plat,
        home=(0, 0, 0.7, 0, 0, 0),
        workspace=((-0.03, 0.03),) * 2 + ((0.65, 0.75),) + ((-0.1, 0.1),) * 3,
    )
    robot = parse_robot(d.urdf())
    rep = cross_check(robot, n_poses=30, seed=1)
    assert rep.q_a_closed_vs_pinocchio < FLOAT64
    assert rep.J_closed_vs_constraints < FLOAT64
    assert rep.fk_ok == 30 and rep.fk_round_trip < FLOAT64


def test_unknown_bundled_name():
    with pytest.raises(Exception, match="bundled robots: stewart_sim"):
        designs.bundled_urdf("kuka")
