"""The example mechanisms pkpmp ships (``urdf/examples``), written by pkpmp from parameters: one of each kind
a closed-loop description brings (``docs/robot-format.md``), in the general model (``<task>``, closures
between any two frames).

- ``five_bar``: a planar five-bar in the y-z plane, closed by a 6-D weld at a revolute cut (its rotation
  rows repeat: a rank-deficient closure); task ``y z``;
- ``five_bar_3d``: the same kind in the x-z plane, closed by a 3-D point; task ``x z``;
- ``robot_delta``: a planar Delta: two motors, upper arms and parallelogram forearms (two rods each,
  revolutes at both ends) to a carriage that translates; three 6-D closures, two between legs (an
  over-constrained loop by design: the parallelograms' rows repeat); task ``y z``;
- ``cad_hexapod``: a 6-SPS hexapod drawn the way CAD exports draw it: ball joints as three revolutes
  joined by massless links, each revolute's origin somewhere along its axis, the legs closed on the
  platform by 6-D welds, the sliders pointing from the tip to the pivot (extension is a negative joint
  value); task ``x y z roll pitch yaw`` (six idle spins: each leg about its axis);
- ``serial_parallel_leg``: a leg with three serial hip motors and two motors on the thigh and shin driving
  the knee and the ankle through rods (a ball joint as three massless revolutes at one end, a 3-D closure
  at the other: two idle spins); task ``x y z roll pitch`` of the foot.

Every example is drawn at its home configuration (the closures exact at zero) with every link frame
aligned with the base, so the joint origins are the differences of the joint positions. Its passive revolute
joints carry a stated range in the block (``<limits><joint>``): the values they take over the workspace box
plus 15 deg on each side (:func:`_with_passive_ranges`), where the drawing's URDF ``<limit>`` is a +-pi
placeholder. ``write_examples``
writes them into ``urdf/examples`` and a test proves the committed files equal the generator output.
The Gepetto collection's files these replace are read where they are (``../shared/external_robots``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from pkpmp.errors import RobotDescriptionError
from pkpmp.robot.urdf_writer import UrdfWriter, number_text, write_generated

__all__ = ["EXAMPLES", "RENAMED", "example_urdf", "renamed_message", "write_examples"]

_GENERATOR = "pkpmp.robot.examples"
#: mass of the links between the revolutes of a ball joint: what CAD exports write, below the importer's
#: massless threshold
_MASSLESS = 1e-9
#: example names that once were Gepetto-derived files, and the pkpmp-written mechanism of the same kind
RENAMED = {"wl16_like": "cad_hexapod", "cassie_like": "serial_parallel_leg"}


#: drive limits of the examples' actuators, (velocity, effort): assumed hobby-servo / small-joint sizes
_SMALL_MOTOR = (6.0, 5.0)  # rad/s, N m
_LEG_MOTOR = (12.0, 60.0)  # rad/s, N m (a legged robot's knee-class joint)
_SLIDER = (0.2, 1000.0)  # m/s, N


def _elbow(motor: np.ndarray, tip: np.ndarray, crank: float, rod: float, outward: np.ndarray) -> np.ndarray:
    """The elbow of a planar two-link leg from ``motor`` to ``tip`` (links ``crank`` then ``rod``), on the side
    of ``outward`` (the two circles' intersection farther along it)."""
    d = tip - motor
    dist = float(np.linalg.norm(d))
    along = (dist**2 + crank**2 - rod**2) / (2 * dist)
    across = math.sqrt(crank**2 - along**2)
    u = d / dist
    normal = outward - (outward @ u) * u
    return motor + along * u + across * normal / np.linalg.norm(normal)


def _block(
    task: tuple[str, str],
    closures: list[tuple[str, str, str]],
    actuators: list[tuple[str, float, float]],
    comment: str = "",
    workspace: dict[str, tuple[float, float]] | None = None,
    radius: float | None = None,
) -> str:
    """The block; ``radius``: the generated collision capsules' radius where the 15 mm default is too thick for
    the example's links (its bars would touch at home)."""
    lines = ['  <pkpmp version="2">']
    if comment:
        lines.append(f"    <!-- {comment} -->")
    if workspace:
        lines.append(f'    <task frame="{task[0]}" coordinates="{task[1]}">')
        for c, (lo, hi) in workspace.items():
            lines.append(f'      <coordinate name="{c}" min="{number_text(lo)}" max="{number_text(hi)}"/>')
        lines.append("    </task>")
    else:
        lines.append(f'    <task frame="{task[0]}" coordinates="{task[1]}"/>')
    for k, (a, b, kind) in enumerate(closures):
        lines.append(f'    <closure name="loop{k + 1}" frame_a="{a}" frame_b="{b}" type="{kind}"/>')
    for joint, lo, hi in actuators:
        lines.append(f'    <actuator joint="{joint}" min="{number_text(lo)}" max="{number_text(hi)}"/>')
    if radius is not None:
        lines.append(
            f'    <limits><collision radius="{number_text(radius)}" source="assumed: bars of this example"/></limits>'
        )
    lines.append("  </pkpmp>")
    return "\n".join(lines)


def _planar_five_bar(name: str, comment: str, plane: str, weld: bool) -> str:
    """A five-bar: motors 100 mm apart, 100 mm cranks, 200 mm rods, the tip 220 mm below the motors at home,
    elbows out; in the ``"yz"`` plane (axes along x) or the ``"xz"`` plane (axes along y)."""
    across = np.array([0.0, 1.0, 0.0]) if plane == "yz" else np.array([1.0, 0.0, 0.0])
    axis = (1, 0, 0) if plane == "yz" else (0, 1, 0)
    motors = [-0.05 * across, 0.05 * across]
    tip = np.array([0.0, 0.0, -0.22])
    elbows = [_elbow(m, tip, 0.1, 0.2, s * across) for m, s in zip(motors, (-1, 1))]
    u = UrdfWriter(name, comment, _GENERATOR)
    for link in ("base", "crank1", "rod1", "crank2", "rod2"):
        u.inertial_link(link)
    u.link("tip1")
    u.link("effector")
    u.link("tip2")
    for k, (m, e) in enumerate(zip(motors, elbows), start=1):
        u.joint(f"mot{k}", "revolute", "base", f"crank{k}", xyz=m, axis=axis, limit=(-0.35, 0.35), drive=_SMALL_MOTOR)
        u.joint(f"elbow{k}", "revolute", f"crank{k}", f"rod{k}", xyz=e - m, axis=axis, limit=(-math.pi, math.pi))
    u.joint("tip1_joint", "fixed", "rod1", "tip1", xyz=tip - elbows[0])
    u.joint("effector_joint", "fixed", "rod1", "effector", xyz=tip - elbows[0])
    if weld:  # the cut next to the tip's revolute: the two frames coincide
        u.joint("pivot", "revolute", "rod2", "tip2", xyz=tip - elbows[1], axis=axis, limit=(-math.pi, math.pi))
    else:
        u.joint("tip2_joint", "fixed", "rod2", "tip2", xyz=tip - elbows[1])
    coords = "y z" if plane == "yz" else "x z"
    u.raw(
        _block(
            ("effector", coords),
            [("tip1", "tip2", "6d" if weld else "3d")],
            [("mot1", -0.35, 0.35), ("mot2", -0.35, 0.35)],
        )
    )
    return u.text()


def _five_bar() -> str:
    return _planar_five_bar(
        "five_bar",
        "five_bar: a planar five-bar (y-z plane) closed by a 6-D weld next to the tip's revolute",
        "yz",
        True,
    )


def _five_bar_3d() -> str:
    return _planar_five_bar(
        "five_bar_3d", "five_bar_3d: a planar five-bar (x-z plane) closed by a 3-D point", "xz", False
    )


def _robot_delta() -> str:
    """Motors 200 mm apart; each arm a planar parallelogram (the motor's 120 mm crank and a passive one 40 mm
    above it) carrying an elbow bar, and a second parallelogram (two 300 mm rods) from the bar to the carriage:
    bar and carriage keep the base's orientation, the effector 300 mm below the motors at home."""
    u = UrdfWriter("robot_delta", "robot_delta: a planar Delta, each arm two parallelograms", _GENERATOR)
    centre, v = np.array([0.0, 0.0, -0.3]), np.array([0.0, 0.0, 0.04])
    axis, turn = (1, 0, 0), (-math.pi, math.pi)
    u.inertial_link("base", 2.0)
    u.inertial_link("carriage", 0.3)
    u.link("effector")
    closures: list[tuple[str, str, str]] = []
    carriage = centre + np.array([0.0, -0.03, 0.0])  # the carriage's frame: rod 1a's end
    for k, side in ((1, -1.0), (2, 1.0)):
        motor, attach = np.array([0.0, 0.1 * side, 0.0]), centre + np.array([0.0, 0.03 * side, 0.0])
        elbow = _elbow(motor, attach, 0.12, 0.3, np.array([0.0, side, 0.0]))
        for link in (f"crank{k}", f"crank{k}p", f"bar{k}", f"rod{k}a", f"rod{k}b"):
            u.inertial_link(link)
        for link in (f"end{k}p", f"bar{k}_top", f"end{k}b", f"carriage{k}b") + (
            () if k == 1 else (f"end{k}a", f"carriage{k}a")
        ):
            u.link(link)
        u.joint(f"mot{k}", "revolute", "base", f"crank{k}", xyz=motor, axis=axis, limit=(-0.3, 0.3), drive=_SMALL_MOTOR)
        u.joint(f"knee{k}", "revolute", f"crank{k}", f"bar{k}", xyz=elbow - motor, axis=axis, limit=turn)
        u.joint(f"pivot{k}", "revolute", "base", f"crank{k}p", xyz=motor + v, axis=axis, limit=turn)
        u.joint(f"knee{k}p", "revolute", f"crank{k}p", f"end{k}p", xyz=elbow - motor, axis=axis, limit=turn)
        u.joint(f"bar{k}_top_joint", "fixed", f"bar{k}", f"bar{k}_top", xyz=v)
        closures.append((f"end{k}p", f"bar{k}_top", "6d"))
        u.joint(f"elbow{k}a", "revolute", f"bar{k}", f"rod{k}a", axis=axis, limit=turn)
        u.joint(f"elbow{k}b", "revolute", f"bar{k}", f"rod{k}b", xyz=v, axis=axis, limit=turn)
        if k == 1:  # the carriage hangs from rod 1a
            u.joint("wrist1a", "revolute", "rod1a", "carriage", xyz=attach - elbow, axis=axis, limit=turn)
        else:
            u.joint(f"wrist{k}a", "revolute", f"rod{k}a", f"end{k}a", xyz=attach - elbow, axis=axis, limit=turn)
            u.joint(f"carriage{k}a_joint", "fixed", "carriage", f"carriage{k}a", xyz=attach - carriage)
            closures.append((f"end{k}a", f"carriage{k}a", "6d"))
        u.joint(f"wrist{k}b", "revolute", f"rod{k}b", f"end{k}b", xyz=attach - elbow, axis=axis, limit=turn)
        u.joint(f"carriage{k}b_joint", "fixed", "carriage", f"carriage{k}b", xyz=attach + v - carriage)
        closures.append((f"end{k}b", f"carriage{k}b", "6d"))
    u.joint("effector_joint", "fixed", "carriage", "effector", xyz=centre - carriage)
    note = "both arms keep the carriage's orientation: over-constrained by design, the closures' rows repeat"
    u.raw(_block(("effector", "y z"), closures, [("mot1", -0.3, 0.3), ("mot2", -0.3, 0.3)], note, radius=0.004))
    return u.text()


def _ball(u: UrdfWriter, prefix: str, parent: str, child: str, centre: np.ndarray, origin: np.ndarray) -> None:
    """A ball joint at ``centre`` as CAD exports write it: revolutes about x, y, z joined by massless links,
    each revolute's origin put somewhere along its own axis (12 mm, 9 mm, 7 mm from the centre; the child's
    frame ends at :func:`_ball_end`); ``origin`` is where ``parent``'s frame is."""
    units = np.eye(3)
    at = [centre - 0.012 * units[0], centre + 0.009 * units[1], centre - 0.007 * units[2]]
    links = [f"{prefix}_link1", f"{prefix}_link2"]
    for link in links:
        u.inertial_link(link, _MASSLESS)
    chain = [parent, *links, child]
    for k, (name, p) in enumerate(zip("xyz", at)):
        u.joint(
            f"{prefix}_r{name}",
            "revolute",
            chain[k],
            chain[k + 1],
            xyz=p - origin,
            axis=units[k],
            limit=(-math.pi, math.pi),
        )
        origin = p


def _ball_end(at_centre: np.ndarray) -> np.ndarray:
    """Where the last revolute of :func:`_ball` sits (the child link's frame origin)."""
    return at_centre - 0.007 * np.array([0.0, 0.0, 1.0])


def _cad_hexapod() -> str:
    """Base pivots at radius 200 mm (350, 10, 110, 130, 230, 250 deg), platform anchors at radius 120 mm
    (330, 30, 90, 150, 210, 270 deg), the platform 350 mm above the base at home."""
    u = UrdfWriter("cad_hexapod", "cad_hexapod: a 6-SPS hexapod drawn as CAD exports draw it", _GENERATOR)
    base_deg = (350, 10, 110, 130, 230, 250)
    top_deg = (330, 30, 90, 150, 210, 270)
    B = [0.2 * np.array([math.cos(math.radians(a)), math.sin(math.radians(a)), 0.0]) for a in base_deg]
    P = [np.array([0.12 * math.cos(math.radians(a)), 0.12 * math.sin(math.radians(a)), 0.35]) for a in top_deg]
    u.inertial_link("base", 5.0)
    u.inertial_link("platform", 1.0)
    for i in range(6):
        u.inertial_link(f"leg{i + 1}_cylinder", 0.3)
        u.inertial_link(f"leg{i + 1}_rod", 0.2)
        if i:
            u.link(f"leg{i + 1}_tip")
            u.link(f"anchor{i + 1}")
    u.link("platform_centre")
    closures, actuators = [], []
    for i, (b, p) in enumerate(zip(B, P), start=1):
        _ball(u, f"leg{i}_base", "base", f"leg{i}_cylinder", b, np.zeros(3))
        slide_from = _ball_end(b)
        towards_pivot = (b - p) / np.linalg.norm(b - p)
        u.joint(
            f"leg{i}_slider",
            "prismatic",
            f"leg{i}_cylinder",
            f"leg{i}_rod",
            xyz=p - slide_from,
            axis=towards_pivot,
            limit=(-0.06, 0.06),
            drive=_SLIDER,
        )
        tip = "platform" if i == 1 else f"leg{i}_tip"
        _ball(u, f"leg{i}_top", f"leg{i}_rod", tip, p, p)
        actuators.append((f"leg{i}_slider", -0.06, 0.06))
    top1 = _ball_end(P[0])
    for i in range(2, 7):
        u.joint(f"anchor{i}_joint", "fixed", "platform", f"anchor{i}", xyz=_ball_end(P[i - 1]) - top1)
        closures.append((f"leg{i}_tip", f"anchor{i}", "6d"))
    u.joint("platform_centre_joint", "fixed", "platform", "platform_centre", xyz=np.array([0.0, 0.0, 0.35]) - top1)
    box = {
        "x": (-0.02, 0.02),
        "y": (-0.02, 0.02),
        "z": (0.33, 0.37),
        "roll": (-0.08, 0.08),
        "pitch": (-0.08, 0.08),
        "yaw": (-0.15, 0.15),
    }
    u.raw(
        _block(
            ("platform_centre", "x y z roll pitch yaw"),
            closures,
            actuators,
            "sliders point from the tip to the pivot: a leg extends with a negative joint value",
            box,
        )
    )
    return u.text()


def _serial_parallel_leg() -> str:
    """Hip yaw, roll and pitch motors in series; the knee driven by a rod from a motor on the thigh, the ankle
    by a rod from a motor on the shin (400 mm thigh and shin, the knee bent 0.3 rad at home)."""
    u = UrdfWriter(
        "serial_parallel_leg", "serial_parallel_leg: serial hip motors, knee and ankle driven by rods", _GENERATOR
    )
    hip = np.zeros(3)
    knee = np.array([0.4 * math.sin(0.3), 0.0, -0.4 * math.cos(0.3)])
    ankle = knee + np.array([-0.4 * math.sin(0.3), 0.0, -0.4 * math.cos(0.3)])
    sole = ankle + np.array([0.04, 0.0, -0.04])
    down_thigh, down_shin = (knee - hip) / 0.4, (ankle - knee) / 0.4
    motor_knee = hip + 0.12 * down_thigh + np.array([0.0, 0.04, 0.0])
    crank_knee = motor_knee + np.array([0.06, 0.0, 0.0])
    lever_knee = knee + 0.08 * down_shin + np.array([0.06, 0.04, 0.0])
    motor_ankle = knee + 0.1 * down_shin + np.array([0.0, -0.04, 0.0])
    crank_ankle = motor_ankle + np.array([0.05, 0.0, 0.0])
    lever_ankle = ankle + np.array([0.06, -0.04, 0.02])
    for link, mass in (
        ("pelvis", 5.0),
        ("hip_yaw_link", 0.5),
        ("hip_roll_link", 0.5),
        ("thigh", 2.0),
        ("shin", 1.5),
        ("foot", 0.5),
        ("knee_crank", 0.1),
        ("knee_rod", 0.1),
        ("ankle_crank", 0.1),
        ("ankle_rod", 0.1),
    ):
        u.inertial_link(link, mass)
    for link in ("sole", "knee_rod_end", "knee_lever", "ankle_rod_end", "ankle_lever"):
        u.link(link)
    y, z, x = (0, 1, 0), (0, 0, 1), (1, 0, 0)
    u.joint("hip_yaw", "revolute", "pelvis", "hip_yaw_link", axis=z, limit=(-0.3, 0.3), drive=_LEG_MOTOR)
    u.joint("hip_roll", "revolute", "hip_yaw_link", "hip_roll_link", axis=x, limit=(-0.3, 0.3), drive=_LEG_MOTOR)
    u.joint("hip_pitch", "revolute", "hip_roll_link", "thigh", axis=y, limit=(-0.3, 0.3), drive=_LEG_MOTOR)
    u.joint("knee", "revolute", "thigh", "shin", xyz=knee - hip, axis=y, limit=(-math.pi, math.pi))
    u.joint("ankle", "revolute", "shin", "foot", xyz=ankle - knee, axis=y, limit=(-math.pi, math.pi))
    u.joint("sole_joint", "fixed", "foot", "sole", xyz=sole - ankle)
    u.joint(
        "motor_knee",
        "revolute",
        "thigh",
        "knee_crank",
        xyz=motor_knee - hip,
        axis=y,
        limit=(-0.3, 0.3),
        drive=_LEG_MOTOR,
    )
    _ball(u, "knee_rod_ball", "knee_crank", "knee_rod", crank_knee, motor_knee)
    u.joint("knee_rod_end_joint", "fixed", "knee_rod", "knee_rod_end", xyz=lever_knee - _ball_end(crank_knee))
    u.joint("knee_lever_joint", "fixed", "shin", "knee_lever", xyz=lever_knee - knee)
    u.joint(
        "motor_ankle",
        "revolute",
        "shin",
        "ankle_crank",
        xyz=motor_ankle - knee,
        axis=y,
        limit=(-0.3, 0.3),
        drive=_LEG_MOTOR,
    )
    _ball(u, "ankle_rod_ball", "ankle_crank", "ankle_rod", crank_ankle, motor_ankle)
    u.joint("ankle_rod_end_joint", "fixed", "ankle_rod", "ankle_rod_end", xyz=lever_ankle - _ball_end(crank_ankle))
    u.joint("ankle_lever_joint", "fixed", "foot", "ankle_lever", xyz=lever_ankle - ankle)
    motors = [(m, -0.3, 0.3) for m in ("hip_yaw", "hip_roll", "hip_pitch", "motor_knee", "motor_ankle")]
    u.raw(
        _block(
            ("sole", "x y z pitch yaw"),
            [("knee_rod_end", "knee_lever", "3d"), ("ankle_rod_end", "ankle_lever", "3d")],
            motors,
            radius=0.008,
        )
    )
    return u.text()


#: example name -> generator of its URDF text
EXAMPLES: dict[str, Callable[[], str]] = {
    "five_bar": _five_bar,
    "five_bar_3d": _five_bar_3d,
    "robot_delta": _robot_delta,
    "cad_hexapod": _cad_hexapod,
    "serial_parallel_leg": _serial_parallel_leg,
}


def example_urdf(name: str) -> str:
    """URDF text of an example mechanism, generated.

    Raises:
        RobotDescriptionError: an unknown name (the message lists the examples, and the kind a removed one
            had).
    """
    if name in RENAMED:
        raise RobotDescriptionError(renamed_message(name))
    if name not in EXAMPLES:
        raise RobotDescriptionError(f"unknown example {name!r}; examples: {', '.join(EXAMPLES)}")
    return _with_passive_ranges(EXAMPLES[name]())


#: the margin the examples' passive-joint ranges leave beyond the values the joints take over the workspace [rad]
RANGE_MARGIN = math.radians(15.0)


def _with_passive_ranges(text: str) -> str:
    """The example with a range for every passive revolute joint in its block (``<limits><joint>``): the values the
    joint takes over the workspace box (its corners and 300 seeded poses, assembled from home) widened by
    :data:`RANGE_MARGIN` on each side, a stated default where the drawing gives none; a joint whose widened range
    would cover a whole turn stays unlimited (a pin joint that turns through)."""
    from pkpmp.mechanism.analysis import ASSEMBLY_TOL
    from pkpmp.mechanism.joints import joint_kind
    from pkpmp.mechanism.sampling import box_corners, sample_box
    from pkpmp.robot.block import parse_robot

    robot = parse_robot(text, source="example")
    mech, m = robot.build_mechanism(), robot.model
    lo, hi = robot.workspace_lower, robot.workspace_upper
    poses = np.concatenate([box_corners(lo, hi), sample_box(lo, hi, 300, np.random.default_rng(0))])
    ids = [j for j in robot.passive_joint_ids if joint_kind(m, j) == "revolute"]
    values = {j: [float(robot.home_q[m.joints[j].idx_q])] for j in ids}
    for x in poses:
        sol = mech.solve(robot.home_q, task=x, max_iter=30)
        if sol.residual < ASSEMBLY_TOL:
            for j in ids:
                values[j].append(float(sol.q[m.joints[j].idx_q]))
    entries = []
    for j in ids:
        a, b = min(values[j]) - RANGE_MARGIN, max(values[j]) + RANGE_MARGIN
        if b - a < 2 * math.pi - 1e-9:
            entries.append(
                f'      <joint name="{m.names[j]}" min="{number_text(round(a, 4))}" max="{number_text(round(b, 4))}" '
                'source="pkpmp example: its range over the workspace box plus 15 deg each side, a stated default"/>'
            )
    if not entries:
        return text
    if "<limits>" in text:
        head, tail = text.split("<limits>", 1)
        return head + "<limits>\n" + "\n".join(entries) + "\n      " + tail.replace("</limits>", "\n    </limits>", 1)
    return text.replace("  </pkpmp>", "    <limits>\n" + "\n".join(entries) + "\n    </limits>\n  </pkpmp>", 1)


def renamed_message(name: str) -> str:
    """The one-line pointer of a removed example name."""
    return (
        f"{name!r} was an example made from a Gepetto file and is no longer shipped (pkpmp ships only what it "
        f"writes): the example of its kind is {RENAMED[name]!r}; the original loads from "
        f"../shared/external_robots/gepetto/{name}/robot.urdf with its YAML"
    )


def write_examples(folder: str | Path, force: bool = False) -> list[Path]:
    """Write every example as ``<folder>/<name>.urdf`` (atomically); returns the paths.

    Raises:
        OutputError: a file exists that pkpmp did not write (without ``force``).
    """
    return write_generated(folder, EXAMPLES, example_urdf, force)
