"""Generators of robot descriptions (URDF tree + ``pkpmp`` block) from design parameters.

Three families:

- :class:`LinearLegDesign` -- legs of variable length between a base pivot and a
  platform anchor: Gough-Stewart / 6-SPS (6-DoF pose) and the paper's length-actuated
  Delta model (3 legs, translation-only pose).
- :class:`RotaryDeltaDesign` -- a Delta with rotary motors at the base, rigid upper
  arms, a universal joint at each elbow and a forearm whose tip meets the platform.

Every generated leg is a serial chain whose joint zero is the *home* configuration:
the leg frames are aligned with the home leg direction, so universal joints stay far
from their gimbal singularity across the workspace. The leg tip is closed onto a
platform anchor by a 3-D point constraint (URDF cannot say this; the ``pkpmp`` block
does, see ``docs/robot-format.md``).

The four bundled robots of DESIGN.md are :data:`BUNDLED`; ``write_bundled`` writes
them into ``urdf/`` and a test proves the committed files equal the generator output.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from pkpmp.errors import RobotDescriptionError
from pkpmp.mechanism.coordinates import (
    COORDINATE_AXIS,
    POSE_CHAIN_ORDER,
    TASK_COORDINATES,
    TRANSLATIONS,
    place_points,
)
from pkpmp.mechanism.legs import rotary_angle
from pkpmp.mechanism.sampling import box_corners, sample_box
from pkpmp.robot.urdf_writer import UrdfWriter, number_text, vector_text, write_generated

__all__ = [
    "LinearLegDesign",
    "RotaryDeltaDesign",
    "BUNDLED",
    "bundled_names",
    "bundled_urdf",
    "write_bundled",
    "generate_urdf",
]

# Tree order of the virtual pose chain: translations, then yaw, pitch, roll, so the
# platform rotation is Rz(yaw) Ry(pitch) Rx(roll).


def _frame_with_z(z: np.ndarray, x_hint: np.ndarray | None = None) -> np.ndarray:
    """Rotation whose third column is ``z`` (unit) and first column close to ``x_hint``."""
    z = z / np.linalg.norm(z)
    if x_hint is None:
        x_hint = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = x_hint - np.dot(x_hint, z) * z
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def _pose_chain(u: UrdfWriter, names: tuple[str, ...]) -> None:
    """Virtual pose chain base -> platform; joint values equal the pose coordinates."""
    order = POSE_CHAIN_ORDER if len(names) == 6 else TRANSLATIONS
    parent = "base"
    for i, c in enumerate(order):
        child = "platform" if i == len(order) - 1 else f"pose_{c}_link"
        u.link(child)
        kind = "prismatic" if c in TRANSLATIONS else "revolute"
        lim = (-10.0, 10.0) if kind == "prismatic" else (-math.pi, math.pi)
        u.joint(f"pose_{c}", kind, parent, child, axis=COORDINATE_AXIS[c], limit=lim)
        parent = child


def _pkpmp_block(
    names: tuple[str, ...],
    workspace: tuple[tuple[float, float], ...],
    home: tuple[float, ...],
    closures: list[tuple[str, str, str]],
    actuators: list[tuple[str, float, float, float]],
    limits: DesignLimits,
) -> str:
    lines = ['  <pkpmp version="1">', '    <pose_chain platform="platform">']
    for c, (lo, hi), h in zip(names, workspace, home):
        lo_, hi_, h_ = number_text(lo), number_text(hi), number_text(h)
        lines.append(f'      <coordinate name="{c}" joint="pose_{c}" min="{lo_}" max="{hi_}" home="{h_}"/>')
    lines.append("    </pose_chain>")
    for name, tip, anchor in closures:
        lines.append(f'    <closure name="{name}" tip="{tip}" anchor="{anchor}"/>')
    for joint, offset, lo, hi in actuators:
        o_, lo_, hi_ = number_text(offset), number_text(lo), number_text(hi)
        lines.append(f'    <actuator joint="{joint}" offset="{o_}" min="{lo_}" max="{hi_}"/>')
    lines += limits.block()
    lines.append("  </pkpmp>")
    return "\n".join(lines)


@dataclass(frozen=True)
class DesignLimits:
    """The limits a generated robot carries (written into its URDF and ``<limits>`` block), each with its source.

    Attributes:
        universal_deg: range of each universal-joint angle, +- [deg].
        cone_deg: half-angle of every ball joint's cone [deg].
        velocity, acceleration, effort: every actuator's drive limits [m/s or rad/s, /s^2, N or N m].
        payload_kg, payload_com: the payload and its centre of mass in the platform frame [kg, m].
        radius, plate, clearance: capsule radius, plate half-thickness and minimum clearance [m].
        source: where the values come from (written with them).
    """

    universal_deg: float
    cone_deg: float
    velocity: float
    acceleration: float
    effort: float
    payload_kg: float
    payload_com: tuple[float, float, float]
    radius: float
    plate: float
    clearance: float
    source: str

    @property
    def drive(self) -> tuple[float, float]:
        return (self.velocity, self.effort)

    @property
    def universal(self) -> tuple[float, float]:
        return (-math.radians(self.universal_deg), math.radians(self.universal_deg))

    def block(self) -> list[str]:
        src = self.source
        com = vector_text(self.payload_com)
        return [
            f'    <limits source="{src}">',
            f'      <ball cone="{number_text(math.radians(self.cone_deg))}" source="{src}"/>',
            f'      <collision radius="{number_text(self.radius)}" plate="{number_text(self.plate)}" '
            f'clearance="{number_text(self.clearance)}" source="{src}"/>',
            f'      <drive velocity="{number_text(self.velocity)}" acceleration="{number_text(self.acceleration)}" '
            f'effort="{number_text(self.effort)}" source="{src}"/>',
            f'      <payload mass="{number_text(self.payload_kg)}" com="{com}" source="{src}"/>',
            "    </limits>",
        ]


#: limits of a design that states none (a custom design): assumed for a lab machine, stated as such
DEFAULT_DESIGN_LIMITS = DesignLimits(
    universal_deg=30.0, cone_deg=45.0, velocity=0.25, acceleration=2.5, effort=2000.0, payload_kg=0.0,
    payload_com=(0.0, 0.0, 0.0), radius=0.015, plate=0.01, clearance=0.005,
    source="pkpmp.robot.designs defaults (a lab machine: cardan +-30 deg, ball joints 45 deg, 0.25 m/s, 2 kN)",
)  # fmt: skip


def _workspace_samples(workspace: tuple[tuple[float, float], ...], n: int, seed: int) -> np.ndarray:
    """Corners of the workspace box plus seeded uniform samples, ``(m, n_pose)``."""
    lo = np.array([w[0] for w in workspace])
    hi = np.array([w[1] for w in workspace])
    return np.concatenate([box_corners(lo, hi), sample_box(lo, hi, n, np.random.default_rng(seed))])


@dataclass(frozen=True)
class LinearLegDesign:
    """Legs of variable length (prismatic actuator between a universal joint and a point).

    Attributes:
        name: robot name.
        comment: one line written at the top of the URDF.
        base_radius: radius of the base pivot circle [m].
        base_angles_deg: angle of each base pivot on its circle [deg], one per leg.
        platform_radius: radius of the platform anchor circle [m].
        platform_angles_deg: angle of each platform anchor [deg], in leg order.
        home: home pose (6 or 3 values) [m, rad].
        workspace: ``(min, max)`` per pose coordinate [m, rad].
        stroke: ``(min, max)`` leg length [m]; ``None`` to derive it from the workspace
            (min/max over corners + seeded samples, widened by ``stroke_margin`` and
            rounded outwards to the millimetre).
        stroke_margin: margin added to a derived stroke [m].
        base_z: height of the base pivots [m]; platform anchors lie in the platform plane.
    """

    name: str
    comment: str
    base_radius: float
    base_angles_deg: tuple[float, ...]
    platform_radius: float
    platform_angles_deg: tuple[float, ...]
    home: tuple[float, ...]
    workspace: tuple[tuple[float, float], ...]
    stroke: tuple[float, float] | None = None
    stroke_margin: float = 0.010
    base_z: float = 0.0
    limits: DesignLimits = field(default=DEFAULT_DESIGN_LIMITS, kw_only=True)

    @property
    def pose_names(self) -> tuple[str, ...]:
        return TASK_COORDINATES if len(self.home) == 6 else TRANSLATIONS

    def base_pivots(self) -> np.ndarray:
        """``(n_legs, 3)`` base pivot positions in the base frame [m]."""
        a = np.deg2rad(self.base_angles_deg)
        r = self.base_radius
        return np.stack([r * np.cos(a), r * np.sin(a), np.full_like(a, self.base_z)], axis=1)

    def platform_anchors(self) -> np.ndarray:
        """``(n_legs, 3)`` platform anchor positions in the platform frame [m]."""
        a = np.deg2rad(self.platform_angles_deg)
        r = self.platform_radius
        return np.stack([r * np.cos(a), r * np.sin(a), np.zeros_like(a)], axis=1)

    def leg_vectors(self, poses: np.ndarray) -> np.ndarray:
        """``(m, n_legs, 3)`` vectors pivot -> anchor for poses ``(m, n_pose)``."""
        return place_points(np.atleast_2d(poses), self.platform_anchors()) - self.base_pivots()

    def resolved_stroke(self) -> tuple[float, float]:
        if self.stroke is not None:
            return self.stroke
        lengths = np.linalg.norm(self.leg_vectors(_workspace_samples(self.workspace, 20000, 0)), axis=-1)
        lo = math.floor((lengths.min() - self.stroke_margin) * 1000.0) / 1000.0
        hi = math.ceil((lengths.max() + self.stroke_margin) * 1000.0) / 1000.0
        return (lo, hi)

    def urdf(self) -> str:
        n = len(self.base_angles_deg)
        if len(self.platform_angles_deg) != n:
            raise RobotDescriptionError(
                f"{self.name}: {n} base angles but {len(self.platform_angles_deg)} platform angles"
            )
        if len(self.home) not in (3, 6) or len(self.workspace) != len(self.home):
            raise RobotDescriptionError(f"{self.name}: home and workspace need 3 or 6 coordinates")
        lo, hi = self.resolved_stroke()
        if not hi > lo > 0:
            raise RobotDescriptionError(f"{self.name}: stroke must satisfy 0 < min < max, got {lo}, {hi}")
        u = UrdfWriter(self.name, self.comment)
        u.link("base")
        _pose_chain(u, self.pose_names)
        B = self.base_pivots()
        P = self.platform_anchors()
        home_dirs = self.leg_vectors(np.array(self.home))[0]
        closures, actuators = [], []
        for i in range(n):
            k = i + 1
            anchor = f"platform_anchor{k}"
            u.link(anchor)
            u.joint(f"platform_anchor{k}_fixed", "fixed", "platform", anchor, xyz=P[i])
            # Leg frame: origin at the base pivot, z along the home leg direction.
            R_leg = _frame_with_z(home_dirs[i])
            names = [f"leg{k}_mount", f"leg{k}_cardan", f"leg{k}_cylinder", f"leg{k}_rod", f"leg{k}_tip"]
            for nm in names:
                u.link(nm)
            u.joint(f"leg{k}_mount_fixed", "fixed", "base", names[0], xyz=B[i], rpy=pin.rpy.matrixToRpy(R_leg))
            rng = self.limits.universal
            u.joint(f"leg{k}_u1", "revolute", names[0], names[1], axis=(1, 0, 0), limit=rng)
            u.joint(f"leg{k}_u2", "revolute", names[1], names[2], axis=(0, 1, 0), limit=rng)
            # Prismatic joint placed at the retracted length: joint value = extension.
            u.joint(
                f"leg{k}_actuator",
                "prismatic",
                names[2],
                names[3],
                xyz=(0, 0, lo),
                axis=(0, 0, 1),
                limit=(0.0, hi - lo),
                drive=self.limits.drive,
            )
            u.joint(f"leg{k}_tip_fixed", "fixed", names[3], names[4])
            closures.append((f"leg{k}", names[4], anchor))
            actuators.append((f"leg{k}_actuator", lo, lo, hi))
        u.raw(_pkpmp_block(self.pose_names, self.workspace, self.home, closures, actuators, self.limits))
        return u.text()


@dataclass(frozen=True)
class RotaryDeltaDesign:
    """Rotary Delta: base motors, upper arms, universal elbows, forearms to the platform.

    Attributes:
        name, comment: as for :class:`LinearLegDesign`.
        base_radius: distance of each motor axis from the base centre [m].
        arm_length: motor axis to elbow centre [m].
        forearm_length: elbow centre to platform anchor [m].
        platform_radius: platform anchor circle [m].
        angles_deg: azimuth of each arm [deg].
        home: home position ``(x, y, z)`` [m] (z < 0: the robot hangs below its base).
        workspace: ``(min, max)`` per coordinate [m].
        stroke_margin: margin added to the motor-angle range derived from the workspace [rad].

    The actuator coordinate is the upper-arm angle below the horizontal [rad]
    (positive down), ``joint value + offset`` with the offset equal to the home angle.
    """

    name: str
    comment: str
    base_radius: float
    arm_length: float
    forearm_length: float
    platform_radius: float
    angles_deg: tuple[float, ...]
    home: tuple[float, float, float]
    workspace: tuple[tuple[float, float], ...]
    stroke_margin: float = 0.05
    limits: DesignLimits = field(default=DEFAULT_DESIGN_LIMITS, kw_only=True)

    def motor_angles(self, positions: np.ndarray) -> np.ndarray:
        """Arm angles below the horizontal [rad], elbow-out branch, ``(m, 3)``.

        Raises:
            RobotDescriptionError: a position the arms cannot reach.
        """
        positions = np.atleast_2d(positions)
        out = np.empty((len(positions), len(self.angles_deg)))
        ez = np.array([0.0, 0.0, 1.0])
        for j, phi in enumerate(np.deg2rad(self.angles_deg)):
            er = np.array([math.cos(phi), math.sin(phi), 0.0])
            # the arm turns about n = ez x er from r0 = la er: n x r0 = -la ez, so th is the angle below horizontal
            v = positions + (self.platform_radius - self.base_radius) * er  # anchor - motor centre
            out[:, j] = rotary_angle(v, self.arm_length * er, -self.arm_length * ez, self.forearm_length, -1.0)
        if not np.isfinite(out).all():
            raise RobotDescriptionError(f"{self.name}: workspace contains unreachable positions")
        return out

    def urdf(self) -> str:
        la, lb = self.arm_length, self.forearm_length
        home = np.array(self.home, dtype=float)
        alpha_home = self.motor_angles(home)[0]
        samples = self.motor_angles(_workspace_samples(self.workspace, 20000, 0))
        lo = math.floor((samples.min() - self.stroke_margin) * 1000.0) / 1000.0
        hi = math.ceil((samples.max() + self.stroke_margin) * 1000.0) / 1000.0
        u = UrdfWriter(self.name, self.comment)
        u.link("base")
        _pose_chain(u, TRANSLATIONS)
        closures, actuators = [], []
        for j, phi in enumerate(np.deg2rad(self.angles_deg)):
            k = j + 1
            er = np.array([math.cos(phi), math.sin(phi), 0.0])
            ez = np.array([0.0, 0.0, 1.0])
            n = np.cross(ez, er)  # motor axis: positive rotation moves the arm down
            a = alpha_home[j]
            arm_dir = math.cos(a) * er - math.sin(a) * ez
            C = self.base_radius * er
            E = C + la * arm_dir
            P_world = home + self.platform_radius * er
            fore_dir = (P_world - E) / np.linalg.norm(P_world - E)
            R_arm = np.stack([n, np.cross(arm_dir, n), arm_dir], axis=1)
            R_fore = np.stack([n, np.cross(fore_dir, n), fore_dir], axis=1)
            anchor = f"platform_anchor{k}"
            u.link(anchor)
            u.joint(f"platform_anchor{k}_fixed", "fixed", "platform", anchor, xyz=self.platform_radius * er)
            names = [f"arm{k}", f"elbow{k}_cardan", f"forearm{k}", f"forearm{k}_tip"]
            for nm in names:
                u.link(nm)
            u.joint(
                f"motor{k}",
                "revolute",
                "base",
                names[0],
                xyz=C,
                rpy=pin.rpy.matrixToRpy(R_arm),
                axis=(1, 0, 0),
                limit=(lo - a, hi - a),
                drive=self.limits.drive,
            )
            u.joint(
                f"elbow{k}_u1",
                "revolute",
                names[0],
                names[1],
                xyz=(0, 0, la),
                rpy=pin.rpy.matrixToRpy(R_arm.T @ R_fore),
                axis=(1, 0, 0),
                limit=self.limits.universal,
            )
            u.joint(f"elbow{k}_u2", "revolute", names[1], names[2], axis=(0, 1, 0), limit=self.limits.universal)
            u.joint(f"forearm{k}_tip_fixed", "fixed", names[2], names[3], xyz=(0, 0, lb))
            closures.append((f"leg{k}", names[3], anchor))
            actuators.append((f"motor{k}", a, lo, hi))
        u.raw(_pkpmp_block(TRANSLATIONS, self.workspace, self.home, closures, actuators, self.limits))
        return u.text()


def _stewart_sim() -> LinearLegDesign:
    # Base pairs at 0/120/240 +- 7.5 deg, platform pairs at 60/180/300 +- 7.5 deg; each
    # base pivot joins the nearest platform anchor (7.5 -> 52.5, 112.5 -> 67.5, ...).
    base = (7.5, 112.5, 127.5, 232.5, 247.5, 352.5)
    plat = (52.5, 67.5, 172.5, 187.5, 292.5, 307.5)
    d15 = math.radians(15.0)
    return LinearLegDesign(
        name="stewart_sim",
        comment="The paper's simulated Stewart platform: base D450 mm, platform D350 mm.",
        base_radius=0.225,
        base_angles_deg=base,
        platform_radius=0.175,
        platform_angles_deg=plat,
        home=(0.0, 0.0, 0.456, 0.0, 0.0, 0.0),
        workspace=((-0.06, 0.06), (-0.06, 0.06), (0.406, 0.506), (-d15, d15), (-d15, d15), (-d15, d15)),
        limits=DesignLimits(
            universal_deg=30.0,
            cone_deg=45.0,
            velocity=0.25,
            acceleration=2.5,
            effort=2000.0,
            payload_kg=10.0,
            payload_com=(0.0, 0.0, 0.05),
            radius=0.015,
            plate=0.01,
            clearance=0.005,
            source="assumed for a lab hexapod of this size: ball-screw legs D30 mm, 0.25 m/s, 2.5 m/s^2, 2 kN; "
            "cardan joints +-30 deg; ball joints 45 deg; a 10 kg payload",
        ),
    )


def _sps6_prototype() -> LinearLegDesign:
    d30 = math.radians(30.0)
    return LinearLegDesign(
        name="sps6_prototype",
        comment="The paper's 6-SPS prototype: base R300 mm, platform R275 mm, leg i joins base i to platform i.",
        base_radius=0.300,
        base_angles_deg=(0.0, 60.0, 120.0, 180.0, 240.0, 300.0),
        platform_radius=0.275,
        platform_angles_deg=(15.0, 45.0, 135.0, 165.0, 255.0, 285.0),
        home=(0.0, 0.0, 1.23887723, 0.0, 0.0, 0.0),
        workspace=((-0.1, 0.1), (-0.1, 0.1), (1.0, 1.45), (-d30, d30), (-d30, d30), (-d30, d30)),
        limits=DesignLimits(
            universal_deg=30.0,
            cone_deg=45.0,
            velocity=0.3,
            acceleration=3.0,
            effort=5000.0,
            payload_kg=50.0,
            payload_com=(0.0, 0.0, 0.1),
            radius=0.025,
            plate=0.02,
            clearance=0.01,
            source="assumed for a prototype of this size: legs D50 mm, 0.3 m/s, 3 m/s^2, 5 kN; cardan joints "
            "+-30 deg; ball joints 45 deg (Table II target 5 reaches 38.7 deg); a 50 kg payload",
        ),
    )


def _delta_kr3_legs() -> LinearLegDesign:
    # The paper's Delta model: three length-actuated legs (stroke 520-640 mm), translation
    # only. The workspace box is the largest centred box found inside the stroke
    # (tests/test_designs.py checks every sampled pose is inside it).
    return LinearLegDesign(
        name="delta_kr3_legs",
        comment="The paper's Delta model (KR 3 D1200 as three length-actuated legs), translation only.",
        base_radius=0.280,
        base_angles_deg=(90.0, 210.0, 330.0),
        platform_radius=0.080,
        platform_angles_deg=(90.0, 210.0, 330.0),
        home=(0.0, 0.0, -0.5375),
        workspace=((-0.07, 0.07), (-0.07, 0.07), (-0.56, -0.515)),
        stroke=(0.520, 0.640),
        limits=DesignLimits(
            universal_deg=30.0,
            cone_deg=45.0,
            velocity=1.0,
            acceleration=20.0,
            effort=500.0,
            payload_kg=3.0,
            payload_com=(0.0, 0.0, -0.02),
            radius=0.015,
            plate=0.01,
            clearance=0.005,
            source="assumed for a KR 3-sized linear Delta: legs D30 mm, 1 m/s, 20 m/s^2, 500 N; cardan joints "
            "+-30 deg; ball joints 45 deg; its rated 3 kg payload",
        ),
    )


def _delta_rotary() -> RotaryDeltaDesign:
    # KUKA publishes no arm lengths for the KR 3 D1200; these are assumed values that give
    # a working envelope of roughly the same size (see docs/robot-format.md).
    return RotaryDeltaDesign(
        name="delta_rotary",
        comment="A rotary Delta of KR 3 D1200-like size (assumed: R200, arm 350, forearm 800, platform R50 mm).",
        base_radius=0.200,
        arm_length=0.350,
        forearm_length=0.800,
        platform_radius=0.050,
        angles_deg=(90.0, 210.0, 330.0),
        home=(0.0, 0.0, -0.800),
        workspace=((-0.25, 0.25), (-0.25, 0.25), (-0.95, -0.65)),
        limits=DesignLimits(
            universal_deg=60.0,
            cone_deg=45.0,
            velocity=10.0,
            acceleration=200.0,
            effort=40.0,
            payload_kg=3.0,
            payload_com=(0.0, 0.0, -0.02),
            radius=0.02,
            plate=0.01,
            clearance=0.005,
            source="assumed for a KR 3-sized rotary Delta: arms D40 mm, motors 10 rad/s, 200 rad/s^2, 40 N m; "
            "elbow cardans +-60 deg; ball joints 45 deg; its rated 3 kg payload",
        ),
    )


BUNDLED: dict[str, Callable[[], LinearLegDesign | RotaryDeltaDesign]] = {
    "stewart_sim": _stewart_sim,
    "sps6_prototype": _sps6_prototype,
    "delta_kr3_legs": _delta_kr3_legs,
    "delta_rotary": _delta_rotary,
}


def bundled_names() -> tuple[str, ...]:
    """Names of the bundled robots, default first."""
    return tuple(BUNDLED)


def generate_urdf(design: LinearLegDesign | RotaryDeltaDesign) -> str:
    """URDF text (tree + ``pkpmp`` block) of a design."""
    return design.urdf()


def bundled_urdf(name: str) -> str:
    """URDF text of a bundled robot, generated from its design parameters.

    Raises:
        RobotDescriptionError: unknown name (the message lists the bundled ones).
    """
    if name not in BUNDLED:
        raise RobotDescriptionError(f"unknown bundled robot {name!r}; bundled robots: {', '.join(BUNDLED)}")
    return BUNDLED[name]().urdf()


def write_bundled(folder: str | Path, force: bool = False) -> list[Path]:
    """Write every bundled robot as ``<folder>/<name>.urdf`` (atomically); returns the paths.

    ``urdf/`` of the repository is written this way (``force=True`` there: the files are the
    generator's own); a test proves the committed files equal the generator output.

    Raises:
        OutputError: a file exists that pkpmp did not write (without ``force``).
    """
    return write_generated(folder, BUNDLED, bundled_urdf, force)
