"""Bad robot descriptions: each gets a RobotDescriptionError that names the problem."""

from __future__ import annotations

import re

import pytest

from pkpmp import RobotDescriptionError, load_robot
from pkpmp.robot import designs, parse_robot

GOOD = designs.bundled_urdf("stewart_sim")
DELTA = designs.bundled_urdf("delta_kr3_legs")


def _bad(text: str, match: str) -> None:
    with pytest.raises(RobotDescriptionError, match=match):
        parse_robot(text)


def test_good_descriptions_load():
    for name in designs.bundled_names():
        r = load_robot(name)
        assert r.n_act == r.n_pose == len(r.legs)


def test_not_urdf():
    _bad("this is not xml", r"is not a URDF file: XML parse error")
    _bad("<sdf><model/></sdf>", r"root element is <sdf>, expected <robot>")


def test_missing_file_lists_bundled(tmp_path):
    with pytest.raises(RobotDescriptionError, match="stewart_sim, sps6_prototype"):
        load_robot(tmp_path / "nope.urdf")


def test_unknown_frame_lists_frames():
    text = GOOD.replace('tip="leg3_tip"', 'tip="leg3_tipp"')
    with pytest.raises(RobotDescriptionError) as e:
        parse_robot(text)
    msg = str(e.value)
    assert "unknown frame 'leg3_tipp'" in msg and "leg3_tip," in msg and "platform_anchor1" in msg


def test_unknown_joint_lists_joints():
    text = GOOD.replace('<actuator joint="leg2_actuator"', '<actuator joint="leg2_act"')
    _bad(text, r"unknown joint 'leg2_act'; the robot has: .*leg2_actuator")


_DANGLING = (
    '  <link name="dangling"/>\n  <joint name="dangling_slide" type="prismatic"><parent '
    'link="base"/><child link="dangling"/><axis xyz="0 0 1"/><limit lower="0" upper="1" '
    'effort="1" velocity="1"/></joint>\n  <pkpmp'
)


def test_actuator_not_in_any_loop():
    text = GOOD.replace("  <pkpmp", _DANGLING).replace(
        '<actuator joint="leg6_actuator"', '<actuator joint="dangling_slide"'
    )
    _bad(text, r"actuator 'dangling_slide' is not in any loop: no closure's leg passes through it")


def test_leg_without_actuator():
    # Actuate a passive joint of leg 2 instead of leg 1's cylinder: leg 1 has no actuator.
    text = GOOD.replace('<actuator joint="leg1_actuator"', '<actuator joint="leg2_u1"')
    _bad(text, r"closure 'leg1': its leg must contain exactly one actuator, found none")


def test_fewer_closures_than_needed():
    text = GOOD.replace('<closure name="leg6" tip="leg6_tip" anchor="platform_anchor6"/>', "")
    _bad(text, r"fewer closures than needed: 5 closures for a 6-DoF platform")


def test_leg_with_extra_joint_breaks_mobility():
    # Turn leg 1's fixed tip joint into a revolute: 4 DoF in a leg closed by 3 constraints.
    text = GOOD.replace(
        '<joint name="leg1_tip_fixed" type="fixed">',
        '<joint name="leg1_tip_fixed" type="revolute"><axis xyz="1 0 0"/><limit lower="-1" '
        'upper="1" effort="1" velocity="1"/>',
    )
    _bad(text, r"6 closures impose 18 constraints but the legs have 19 joint DoF")


def test_duplicate_names():
    _bad(
        GOOD.replace('<link name="leg2_cardan"/>', '<link name="leg2_cardan"/>\n  <link name="leg2_cardan"/>'),
        r"duplicate link name 'leg2_cardan'",
    )
    _bad(GOOD.replace('name="leg2_u2"', 'name="leg2_u1"'), r"duplicate joint name 'leg2_u1'")
    _bad(GOOD.replace('<closure name="leg2"', '<closure name="leg1"'), r"duplicate closure name 'leg1'")
    _bad(
        GOOD.replace('<actuator joint="leg2_actuator"', '<actuator joint="leg1_actuator"'),
        r"joint 'leg1_actuator' is declared as an actuator twice",
    )


def test_non_positive_stroke():
    text = re.sub(
        r'(<actuator joint="leg4_actuator" offset="[^"]+" min=")([^"]+)(" max=")([^"]+)"',
        lambda m: f'{m.group(1)}{m.group(4)}{m.group(3)}{m.group(4)}"',
        GOOD,
    )
    _bad(text, r"actuator 'leg4_actuator': stroke max .* must be greater than min .* \(non-positive stroke\)")


def test_missing_pose_chain():
    text = re.sub(r"<pose_chain.*?</pose_chain>", "", GOOD, flags=re.S)
    _bad(text, r"the pkpmp block has no <pose_chain>")
    _bad(re.sub(r"<pkpmp.*?</pkpmp>", "", GOOD, flags=re.S), r"has no <pkpmp> block")


def test_loop_closing_joint_as_second_parent():
    text = GOOD.replace(
        "  <pkpmp",
        '  <joint name="leg1_close" type="fixed"><parent link="leg1_tip"/>'
        '<child link="platform_anchor1"/></joint>\n  <pkpmp',
    )
    _bad(
        text,
        r"link 'platform_anchor1' has two parent joints \('platform_anchor1_fixed' and "
        r"'leg1_close'\); URDF is a tree: close the loop with a <closure",
    )


def test_pose_chain_order_and_types():
    _bad(
        GOOD.replace('<coordinate name="roll" joint="pose_roll"', '<coordinate name="roll" joint="pose_yaw"'),
        r"pose coordinate 'roll': joint 'pose_yaw' is JointModelRZ; it must be revolute about the X axis",
    )
    _bad(GOOD.replace('name="pitch" joint', 'name="pitchh" joint'), r"pose chain coordinates are")


def test_offset_that_contradicts_geometry():
    from pkpmp.kinematics import ClosedFormKinematics

    text = re.sub(
        r'(<actuator joint="leg2_actuator" offset=")([^"]+)"',
        lambda m: f'{m.group(1)}{float(m.group(2)) + 0.01}"',
        GOOD,
    )
    robot = parse_robot(text)
    with pytest.raises(
        RobotDescriptionError,
        match=r"leg 'leg2': actuator 'leg2_actuator' offset .* "
        r"does not match the geometry",
    ):
        ClosedFormKinematics(robot)


def test_home_outside_workspace():
    _bad(GOOD.replace('home="0.456"', 'home="0.6"'), r"pose coordinate 'z': home 0.6 outside its workspace")
