"""Descriptions written for other tools: URDF + closure YAML (the ten Gepetto files), MJCF, ``pkpmp import``.

References: the ten files as their authors wrote them (read where they are, ``../shared/external_robots``,
never copied into the project: the tests that need them skip, saying so, where the corpus is absent); a 3-RPS
platform written twice by hand, as MJCF (read through Pinocchio's MJCF parser) and as URDF + YAML (through
the URDF parser and a re-typed ball joint), whose q_a and J_inv must agree; the pkpmp-format file ``pkpmp
import`` writes, which must load as the same robot as its source.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import GEPETTO, needs_external

import pkpmp
from pkpmp import PMPConfig, run_pmp
from pkpmp.cli import main
from pkpmp.errors import RobotDescriptionError
from pkpmp.importer import import_description, same_robot_gap
from pkpmp.kinematics import PinocchioKinematics
from pkpmp.kinematics.crosscheck import cross_check
from pkpmp.robot.loader import load_robot

DATA = Path(__file__).parent / "data"
RPS3 = DATA / "rps3"
#: the Gepetto files that load as their YAML says (disney_like and kangaroo_like cannot: see below);
#: digit_like takes seconds to size its workspace, so its cases run with the slow tests
LOADS = ["5bar_linkage", "5bar_linkage_iso3d", "5bar_linkage_iso6d", "cassie_like",
         pytest.param("digit_like", marks=pytest.mark.slow), "robot_delta", "talos_like", "wl16_like"]  # fmt: skip
PARALLEL = ["5bar_linkage", "5bar_linkage_iso3d", "robot_delta", "wl16_like"]


def _gepetto(name: str, **kw) -> pkpmp.Robot:
    return _loaded(name) if not kw else load_robot(GEPETTO / name / "robot.urdf", **kw)


@functools.cache
def _loaded(name: str) -> pkpmp.Robot:  # digit_like takes seconds to size its workspace: load each once
    return load_robot(GEPETTO / name / "robot.urdf")


@pytest.mark.parametrize("name", LOADS)
@needs_external
@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_each_gepetto_file_loads_with_its_yaml_and_reports_what_it_inferred(name):
    robot = _gepetto(name)
    text = robot.summary()
    for what in ("inferred   task:", "inferred   stroke", "inferred   home:", "inferred   workspace:"):
        assert what in text
    assert robot.mobility.task == robot.n_act == robot.n_pose


@needs_external
def test_pkpmp_check_finds_the_yaml_beside_the_urdf(capsys):
    assert main(["check", str(GEPETTO / "5bar_linkage" / "robot.urdf"), "--poses", "8"]) == 0
    out = capsys.readouterr().out
    assert "+ robot.yaml" in out and "inferred   stroke mot1: no limits in the source" in out


@pytest.mark.parametrize("name", LOADS)
@needs_external
def test_their_kinematics_agree_three_ways(name):
    # Pinocchio's constraint Jacobians, central differences and CasADi FK (by continuation from home)
    robot = _gepetto(name)
    report = cross_check(robot, n_poses=10, seed=0)
    assert report.agrees, report.lines(robot)


@pytest.mark.slow
@needs_external
def test_a_drawing_near_a_singularity_gets_its_default_strokes_centred_away_from_it():
    robot = _gepetto("digit_like")  # its shin rods are drawn where J_inv is badly conditioned
    assert "moved by -0.1 rad where J_inv is better conditioned" in robot.inferred["stroke motor_shin1"]
    given = _gepetto("robot_delta", strokes=["mot1_rod1=0.6972:1.1972", "mot1_rod2=-1.083866:-0.583866"])
    assert given.inferred["stroke mot1_rod1"] == "given"
    np.testing.assert_allclose(given.stroke_lower, [0.6972, -1.083866])
    assert cross_check(given, n_poses=10).agrees


@needs_external
@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_the_ones_that_cannot_be_driven_say_why():
    with pytest.raises(RobotDescriptionError, match=r"cannot assemble .* closure '\[closedloop7_B, "
                       r"closedloop7_A\] \(6d\)' stays 0\.07\d+ \(m or rad\) apart"):  # fmt: skip
        _gepetto("kangaroo_like")
    with pytest.raises(RobotDescriptionError, match="the actuators do not determine the task: .* 1 DoF"):
        _gepetto("disney_like")


@pytest.mark.slow
@pytest.mark.parametrize("name", PARALLEL)
@needs_external
def test_the_parallel_ones_move_to_a_target(name, tmp_path):
    robot = _gepetto(name)
    target = robot.home_pose + 0.5 * (robot.workspace_upper - robot.home_pose)
    schema = PinocchioKinematics(robot)
    q_t = schema.q_a(torch.as_tensor(target))
    res = run_pmp(schema, q_t, torch.as_tensor(robot.home_pose), PMPConfig(K=60.0, duration=2.0))
    assert res.status == ("ok",)
    np.testing.assert_allclose(res.final_pose[0].numpy(), target, atol=1e-7, rtol=0)
    fk = pkpmp.fk_cross_check(robot, res)
    assert fk.fk_ok.all() and fk.position_disagreement[0] < 1e-7
    values = [str(v if c in ("x", "y", "z") else np.degrees(v)) for v, c in zip(target, robot.pose_names)]  # m, deg
    args = ["move", str(GEPETTO / name / "robot.urdf"), "--out", str(tmp_path), "--duration", "2",
            "--target-pose", *values]  # fmt: skip
    assert main(args) == 0


@pytest.mark.slow
@pytest.mark.parametrize("name", ["5bar_linkage", "robot_delta"])
@needs_external
def test_the_five_bar_and_the_planar_delta_train(name):
    robot = _gepetto(name)
    recipe = pkpmp.learn.RECIPES["quick"].with_overrides(n_samples=3000, epochs=6)
    res = pkpmp.train_schema(robot, pkpmp.build_model(robot, "pinn"), recipe, progress=False)
    assert np.isfinite(res.val_rmse) and res.history[-1, 2] < res.history[0, 2]


def test_mjcf_and_urdf_yaml_of_the_same_robot_agree():
    mjcf = load_robot(RPS3 / "rps3.xml")
    urdf = load_robot(RPS3 / "robot.urdf")
    assert mjcf.task.frame == urdf.task.frame == "platform" and mjcf.pose_names == ("z", "roll", "pitch")
    assert [j.shortname() for j in mjcf.model.joints][1:].count("JointModelSpherical") == 1
    assert same_robot_gap(mjcf, urdf) < 1e-12 and same_robot_gap(urdf, mjcf) < 1e-12
    # the slide ranges are read as metres (Pinocchio 4.1 converts them as degrees)
    np.testing.assert_allclose(mjcf.stroke_upper, [0.08] * 3)
    assert cross_check(mjcf, n_poses=10).agrees


@pytest.mark.parametrize("source", [pytest.param(GEPETTO / "5bar_linkage" / "robot.urdf", marks=needs_external),
                                    pytest.param(GEPETTO / "cassie_like" / "robot.urdf", marks=needs_external),
                                    RPS3 / "rps3.xml"], ids=["five_bar", "cassie", "mjcf"])  # fmt: skip
@pytest.mark.slow  # several seconds: the slow suite (.ci/run runs it)
def test_import_writes_an_editable_file_that_loads_as_the_same_robot(source, tmp_path):
    out = tmp_path / "robot.urdf"
    path, gap = import_description(source, out)
    assert path == out and gap <= 1e-12
    text = out.read_text()
    assert "<pkpmp" in text and "<!-- stroke of" in text and "<coordinate" in text
    a, b = load_robot(source), load_robot(out)
    assert same_robot_gap(a, b) <= 1e-12 and a.geometry_hash == b.geometry_hash
    assert main(["import", str(source), "--out", str(out)]) == 0  # pkpmp wrote it: may replace it


def _mjcf(tmp_path, text: str) -> Path:
    p = tmp_path / "bad.xml"
    p.write_text(text)
    return p


@needs_external
def test_bad_imports_give_one_line_and_write_nothing(tmp_path, capsys):
    good = (RPS3 / "rps3.xml").read_text()
    yaml_text = (GEPETTO / "5bar_linkage" / "robot.yaml").read_text()
    urdf = GEPETTO / "5bar_linkage" / "robot.urdf"
    cases = {
        "frame": ("urdf", yaml_text.replace("closedloop1_A", "closedloop1_Z"), "unknown frame 'closedloop1_Z'"),
        "yaml": ("urdf", "closed_loop: [[a, b]\n", "not valid YAML"),
        "type": ("urdf", yaml_text.replace("6d", "4d"), "closure type '4d' is not supported"),
        "motor": ("urdf", yaml_text.replace("mot1", "mot9"), "unknown joint 'mot9'"),
        "class": ("mjcf", good.replace('class="pivot"/>', 'class="nosuch"/>', 1), "class 'nosuch' is not defined"),
        "equality": (
            "mjcf",
            good.replace("</equality>", '<joint joint1="pivot1" joint2="pivot2" polycoef="0 1 0.5 0 0"/></equality>'),
            "is not linear",
        ),  # fmt: skip
        "xml": ("mjcf", good[:200], "XML parse error"),
    }
    for name, (kind, text, message) in cases.items():
        out = tmp_path / f"{name}.urdf"
        if kind == "urdf":
            y = tmp_path / f"{name}.yaml"
            y.write_text(text)
            args = ["import", str(urdf), "--closures", str(y), "--out", str(out)]
        else:
            args = ["import", str(_mjcf(tmp_path, text)), "--out", str(out)]
        assert main(args) == 2, name
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1 and "Traceback" not in err, (name, err)
        assert not out.exists(), name
    # a frame list of a large file names close matches, not all of them
    with pytest.raises(RobotDescriptionError) as e:
        y = tmp_path / "k.yaml"
        y.write_text((GEPETTO / "kangaroo_like" / "robot.yaml").read_text().replace("closedloop0_B", "closedloop0_X"))
        load_robot(GEPETTO / "kangaroo_like" / "robot.urdf", closures=y)
    assert "closest: closedloop0_B" in str(e.value) and len(str(e.value)) < 400


@needs_external
def test_sdf_and_missing_closures_are_refused_with_what_to_do(tmp_path):
    sdf = tmp_path / "robot.sdf"
    sdf.write_text('<sdf version="1.9"><model name="m"/></sdf>')
    with pytest.raises(RobotDescriptionError, match="SDFormat: this Pinocchio is built without SDFormat support"):
        load_robot(sdf)
    lone = tmp_path / "lone.urdf"
    lone.write_text((GEPETTO / "5bar_linkage" / "robot.urdf").read_text())
    with pytest.raises(RobotDescriptionError, match=r"no <pkpmp> block and no closure file .*--closures"):
        load_robot(lone)
    with pytest.raises(RobotDescriptionError, match="--task: .* is a pose-chain robot"):
        load_robot("stewart_sim", task="platform:x")


def test_a_yaml_can_retype_joints_and_give_no_types(tmp_path):
    y = tmp_path / "r.yaml"
    y.write_text("closed_loop: [[tip2, anchor2], [tip3, anchor3]]\nname_mot: [slide1, slide2, slide3]\n"
                 "joint_name: [ball1]\njoint_type: [UJOINT_XY]\n")  # fmt: skip
    with pytest.raises(RobotDescriptionError):  # 6d closures and a universal joint: over-constrained, refused
        load_robot(RPS3 / "robot.urdf", closures=y, task="platform:z,roll,pitch")
    y.write_text((RPS3 / "robot.yaml").read_text().replace("SPHERICAL", "HELICAL"))
    with pytest.raises(RobotDescriptionError, match="joint_type 'HELICAL' of joint 'ball1' is not supported"):
        load_robot(RPS3 / "robot.urdf", closures=y)
