"""Probes: small descriptions written here, each reproducing one feature of files people write for other
tools (a root body offset, a keyframe, several top-level defaults, an unlimited hinge, a free joint, a joint
coupling, a CAD-rounded angle, continuous joints on any axis, several limbs). They are pkpmp's own text,
not copies: the third-party files they stand for are read where they live (``../shared/external_robots``).

The planar five-bar of every probe: motors 100 mm apart on the x axis, 100 mm cranks, 200 mm rods meeting
at the tip, moving in the x-z plane (hinge axes along -y, so a positive angle lifts a crank). At zero the
legs lie straight along +x (drawn at a singular pose, open by 100 mm); :data:`FIVE_BAR_HOME` is the
assembled configuration with the tip 269 mm above the motors, elbows out.
"""

from __future__ import annotations

import math
from pathlib import Path

#: an assembled configuration of the five-bar (motors, then elbows) [rad]
FIVE_BAR_HOME = {"mot1": 2.0, "elbow1": -0.905, "mot2": 1.14, "elbow2": 0.906}
#: the motors' ranges [rad]
FIVE_BAR_RANGE = {"mot1": (1.6, 2.4), "mot2": (0.74, 1.54)}
HALF_PI = repr(math.pi / 2)


def five_bar_mjcf(
    root_pos: str | None = None,
    keyframe: bool = False,
    split_defaults: bool = False,
    unlimited: bool = False,
    free_root: bool = False,
    sdf_geom: bool = False,
) -> str:
    """The five-bar as MJCF: a ``base`` root body, ``<equality><connect>`` between sites ``tip1`` and ``tip2``,
    a site ``effector`` at the tip, position actuators on ``mot1`` and ``mot2``.

    Args:
        root_pos: the root body's ``pos`` (Pinocchio's MJCF parser drops it; MuJoCo does not).
        keyframe: a ``<key name="home">`` at :data:`FIVE_BAR_HOME` (the file itself is drawn at zero).
        split_defaults: the defaults written in two top-level ``<default>`` sections, a class in the second.
        unlimited: the motors without ``range`` (an unlimited hinge).
        free_root: a free joint on the root body (the keyframe then gives its pose too).
        sdf_geom: a geom of type ``sdf`` (needs a MuJoCo plugin; kinematics does not need it).
    """
    rng = {m: "" if unlimited else f' range="{lo} {hi}"' for m, (lo, hi) in FIVE_BAR_RANGE.items()}
    crank = '    <default class="crank">\n      <joint damping="0.1"/>\n    </default>\n  </default>\n'
    if split_defaults:
        defaults = ('  <default>\n    <joint type="hinge" axis="0 -1 0"/>\n  </default>\n'
                    '  <default>\n    <geom type="capsule" size="0.004"/>\n' + crank)  # fmt: skip
    else:
        defaults = ('  <default>\n    <joint type="hinge" axis="0 -1 0"/>\n    <geom type="capsule" size="0.004"/>\n'
                    + crank)  # fmt: skip
    pos = f' pos="{root_pos}"' if root_pos else ""
    free = '\n      <freejoint name="float"/>' if free_root else ""
    sdf = '\n      <geom type="sdf" name="bump"><plugin instance="torus"/></geom>' if sdf_geom else ""
    legs = ""
    for k, x in ((1, -0.05), (2, 0.05)):
        effector = '\n          <site name="effector" pos="0.2 0 0"/>' if k == 1 else ""
        legs += f"""
      <body name="crank{k}" pos="{x} 0 0" childclass="crank">
        <joint name="mot{k}"{rng[f"mot{k}"]}/>
        <geom fromto="0 0 0 0.1 0 0"/>
        <body name="rod{k}" pos="0.1 0 0">
          <joint name="elbow{k}"/>
          <geom fromto="0 0 0 0.2 0 0"/>
          <site name="tip{k}" pos="0.2 0 0"/>{effector}
        </body>
      </body>"""
    key = ""
    if keyframe:
        free_q = "0.1 0 0.5 1 0 0 0 " if free_root else ""
        h = FIVE_BAR_HOME
        values = f"{free_q}{h['mot1']} {h['elbow1']} {h['mot2']} {h['elbow2']}"
        key = f'\n  <keyframe>\n    <key name="home" qpos="{values}"/>\n  </keyframe>'
    plugin = ('\n  <extension>\n    <plugin plugin="mujoco.sdf.torus">\n      <instance name="torus"/>\n    </plugin>\n'
              "  </extension>" if sdf_geom else "")  # fmt: skip
    return f"""<mujoco model="probe_five_bar">
  <compiler angle="radian"/>{plugin}
{defaults}  <worldbody>
    <body name="base"{pos}>{free}{sdf}
      <geom type="box" size="0.08 0.01 0.01"/>{legs}
    </body>
  </worldbody>
  <equality>
    <connect site1="tip1" site2="tip2"/>
  </equality>
  <actuator>
    <position name="m1" joint="mot1"/>
    <position name="m2" joint="mot2"/>
  </actuator>{key}
</mujoco>
"""


def five_bar_urdf(
    turn1: str = HALF_PI, turn2: str = HALF_PI, continuous: bool = False, collisions: dict[str, str] | None = None
) -> tuple[str, str]:
    """The five-bar as URDF + closure YAML (the Gepetto convention): ``(urdf, yaml)``. Each motor frame is
    turned by ``rpy="turn 0 0"`` about x and turns about its z axis, as CAD exports draw it; ``turn1 =
    "1.57075"`` is a right angle rounded by CAD (the motors' axes 46 urad from parallel: the loop, closed by
    a 6-D closure at a revolute ``pivot``, is over-constrained and no longer closes exactly). ``continuous``:
    every joint ``continuous`` about ``0 -1 0`` without turns, the motors unlimited. ``collisions``: link name
    -> the ``<collision>`` elements of that link (collision geometry of its own, as CAD exports write it)."""

    def joint(name: str, kind: str, parent: str, child: str, xyz: str, rpy: str = "0 0 0") -> str:
        axis = "" if kind == "fixed" else f'<axis xyz="{"0 -1 0" if continuous else "0 0 1"}"/>'
        lim = FIVE_BAR_RANGE.get(name)
        limit = (
            f'<limit lower="{lim[0]}" upper="{lim[1]}" effort="1" velocity="1"/>' if lim and kind == "revolute" else ""
        )
        return (f'  <joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
                f'<origin xyz="{xyz}" rpy="{rpy}"/>{axis}{limit}</joint>')  # fmt: skip

    motor = "continuous" if continuous else "revolute"
    t1, t2 = ("0", "0") if continuous else (turn1, turn2)
    inertia = (
        '<inertial><mass value="0.1"/><inertia ixx="1e-4" iyy="1e-4" izz="1e-4" ixy="0" ixz="0" iyz="0"/></inertial>'
    )
    links = ["base", "crank1", "rod1", "tip1", "crank2", "rod2", "tip2", "effector"]
    own = collisions or {}
    lines = ['<robot name="probe_five_bar">'] + [f'  <link name="{n}">{inertia}{own.get(n, "")}</link>' for n in links]
    lines += [
        joint("mot1", motor, "base", "crank1", "-0.05 0 0", f"{t1} 0 0"),
        joint("elbow1", "continuous", "crank1", "rod1", "0.1 0 0"),
        joint("tip1_joint", "fixed", "rod1", "tip1", "0.2 0 0"),
        joint("effector_joint", "fixed", "rod1", "effector", "0.2 0 0"),
        joint("mot2", motor, "base", "crank2", "0.05 0 0", f"{t2} 0 0"),
        joint("elbow2", "continuous", "crank2", "rod2", "0.1 0 0"),
        joint("pivot", "continuous", "rod2", "tip2", "0.2 0 0"),
        "</robot>",
    ]
    return "\n".join(lines) + "\n", "closed_loop: [[tip1, tip2]]\ntype: [6d]\nname_mot: [mot1, mot2]\n"


def write(folder: Path, name: str, text: str) -> Path:
    p = folder / name
    p.write_text(text)
    return p


def home_options() -> list[str]:
    """:data:`FIVE_BAR_HOME` as ``--home`` values."""
    return [f"{k}={v}" for k, v in FIVE_BAR_HOME.items()]


#: the quadruped's legs: name -> hip position on the torso [m]
QUADRUPED_LEGS = {"fl": (0.2, 0.1), "fr": (0.2, -0.1), "hl": (-0.2, 0.1), "hr": (-0.2, -0.1)}


def quadruped_urdf() -> tuple[str, str]:
    """A quadruped-like robot as URDF + closure YAML: a torso (the root) and four legs, each the five-bar
    hung upside down from its hip (a fixed joint turned half a turn about x), its tip a site ``foot_LEG``;
    eight motors. Joint names carry the leg (``mot1_fl``...); :func:`quadruped_home` assembles it."""
    inertia = (
        '<inertial><mass value="0.1"/><inertia ixx="1e-4" iyy="1e-4" izz="1e-4" ixy="0" ixz="0" iyz="0"/></inertial>'
    )
    links, joints, pairs, motors = ["torso"], [], [], []
    for leg, (x, y) in QUADRUPED_LEGS.items():
        hip = f"hip_{leg}"
        links.append(hip)
        joints.append(f'  <joint name="{hip}_joint" type="fixed"><parent link="torso"/><child link="{hip}"/>'
                      f'<origin xyz="{x} {y} 0" rpy="{math.pi!r} 0 0"/></joint>')  # fmt: skip
        for k, dx in ((1, -0.05), (2, 0.05)):
            lo, hi = FIVE_BAR_RANGE[f"mot{k}"]
            crank, rod, tip = f"crank{k}_{leg}", f"rod{k}_{leg}", f"tip{k}_{leg}"
            links += [crank, rod, tip]
            joints += [
                f'  <joint name="mot{k}_{leg}" type="revolute"><parent link="{hip}"/><child link="{crank}"/>'
                f'<origin xyz="{dx} 0 0" rpy="{HALF_PI} 0 0"/><axis xyz="0 0 1"/>'
                f'<limit lower="{lo}" upper="{hi}" effort="1" velocity="1"/></joint>',
                f'  <joint name="elbow{k}_{leg}" type="continuous"><parent link="{crank}"/><child link="{rod}"/>'
                '<origin xyz="0.1 0 0"/><axis xyz="0 0 1"/></joint>',
                (f'  <joint name="tip1_joint_{leg}" type="fixed">' if k == 1 else
                 f'  <joint name="pivot_{leg}" type="continuous"><axis xyz="0 0 1"/>')
                + f'<parent link="{rod}"/><child link="{tip}"/><origin xyz="0.2 0 0"/></joint>',
            ]  # fmt: skip
            motors.append(f"mot{k}_{leg}")
        links.append(f"foot_{leg}")
        joints.append(f'  <joint name="foot_{leg}_joint" type="fixed"><parent link="rod1_{leg}"/>'
                      f'<child link="foot_{leg}"/><origin xyz="0.2 0 0"/></joint>')  # fmt: skip
        pairs.append(f"[tip1_{leg}, tip2_{leg}]")
    text = ['<robot name="probe_quadruped">'] + [f'  <link name="{n}">{inertia}</link>' for n in links] + joints
    kinds = ", ".join(["6d"] * len(pairs))
    yaml = f"closed_loop: [{', '.join(pairs)}]\ntype: [{kinds}]\nname_mot: [{', '.join(motors)}]\n"
    return "\n".join([*text, "</robot>"]) + "\n", yaml


def quadruped_home() -> dict[str, float]:
    """Every leg at :data:`FIVE_BAR_HOME`."""
    return {f"{j}_{leg}": v for leg in QUADRUPED_LEGS for j, v in FIVE_BAR_HOME.items()}


def box_stl(half: float) -> str:
    """An ASCII STL of the cube ``[-half, half]^3`` [m]: 12 triangles, outward normals."""
    facets = []
    for axis in range(3):
        for sign in (1.0, -1.0):
            u, v = [k for k in range(3) if k != axis]
            corners = []
            for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = [0.0, 0.0, 0.0]
                p[axis], p[u], p[v] = sign * half, a * half, b * half
                corners.append(p)
            if sign < 0:
                corners.reverse()
            n = [0.0, 0.0, 0.0]
            n[axis] = sign
            for tri in ((0, 1, 2), (0, 2, 3)):
                vertices = "".join(
                    f"      vertex {c[0]:.6f} {c[1]:.6f} {c[2]:.6f}\n" for c in (corners[i] for i in tri)
                )
                facets.append(
                    f"  facet normal {n[0]:g} {n[1]:g} {n[2]:g}\n    outer loop\n{vertices}    endloop\n  endfacet\n"
                )
    return "solid box\n" + "".join(facets) + "endsolid box\n"
