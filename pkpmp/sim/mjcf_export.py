"""Any robot pkpmp loads as a MuJoCo model: MJCF text (``pkpmp export mjcf``) and the compiled ``MjModel``.

What is written, from the robot's Pinocchio model (so every description pkpmp reads exports the same way):

- **bodies**: one per moving Pinocchio joint (its URDF link's name), in the tree order of the model, each
  **drawn at the assembled home**: a body's ``pos``/``quat`` is its joint frame at home relative to its
  parent's, so ``qpos0`` is an assembled configuration and MuJoCo's equality constraints start satisfied;
- **joints**: revolute and continuous -> ``hinge``, prismatic -> ``slide``, spherical -> ``ball``, each at its
  body's origin with its axis in the body frame; a hinge's or slide's ``ref`` is its home value, so MuJoCo's
  ``qpos`` of a joint *is* pkpmp's (Pinocchio's) joint value. Held joints are welded (no joint). A platform on a
  virtual pose chain keeps the chain as joints (a Delta's 3-DoF chain is what holds its platform level), on
  bodies of :data:`EXPORT_DEFAULTS` ``virtual_mass`` (MuJoCo refuses massless moving bodies);
- **inertias**: the description's (Pinocchio's ``model.inertias``, fixed links merged); a moving body without
  one, or with less than :data:`~pkpmp.robot.importing.MASSLESS_KG` (the links between the revolutes of a CAD
  ball joint), gets ``default_mass`` as a 20 mm rod through its joint, its child joints and its frames, and the
  export says which (:attr:`MjcfExport.notes`);
- **joint ranges**: passive joints' limits (:attr:`pkpmp.robot.Robot.limits`) and the actuators' strokes
  (in joint values), ``limited="true"``; a ball joint's cone is not a MuJoCo limit (MuJoCo's ball range bounds
  the rotation angle about any axis): noted, and checked by pkpmp instead;
- **closures**: one equality per closure between two sites at its frames, ``<connect site1 site2>`` for a
  3-D closure and ``<weld site1 site2>`` for a 6-D one (a loop that keeps only some rows, ``rows="x y rz"``,
  exports as a weld: MuJoCo's soft constraints take the redundant rows of a planar loop), with
  ``solref``/``solimp`` of :data:`EXPORT_DEFAULTS`;
- **servos**: one ``<general>`` actuator per pkpmp actuator whose ``ctrl`` is the actuator coordinate
  ``q_a = joint value + offset`` [m or rad] exactly as pkpmp defines it: force ``kp (ctrl - q_a) - kv dq``,
  ``gainprm = kp``, ``biasprm = (-kp offset, -kp, -kv)``. Gains, a stated formula: a first-order lag of
  ``lag_time`` tau for the load each actuator moves, ``m = m_eff + armature``: ``m_eff`` [kg or kg m^2] the
  closed mechanism's inertia at home seen by that actuator (MuJoCo's constrained forward dynamics of the model:
  a unit force on that actuator's joint alone gives it the acceleration ``1 / m_eff``), ``armature`` the
  drive's reflected rotor inertia on the joint (``armature_ratio`` x ``m_eff``): ``kv = m k / tau``, ``kp = kv / tau``
  with ``k = stiffness_ratio`` (the mass pole ``kv / m_eff = k / tau`` is ``k`` times faster than the lag's,
  ``1 / tau``, so the servo follows a set-point step like the fake drives' lag); ``forcerange`` from the
  drive's effort limit where it is finite;
- **the output**: a site at the task frame and one at its reference frame (the pose is read as pkpmp reads it:
  ``ref^-1 * out``, ``x y z roll pitch yaw``); a rigid child body ``tool`` at the output frame carrying a
  force and a torque sensor at its site (a sensor on a body loaded only through equality constraints reads
  0, so the tool hangs off the output body through the tree);
- **collision geometry**: the description's own ``<collision>`` elements (primitives, STL/OBJ meshes) as geoms on
  their bodies, and the tool's sphere: they touch obstacles (``contype`` 2 against the obstacles' ``conaffinity``
  2), never each other (pkpmp's clearance limits keep the links apart); pkpmp's generated capsules are not
  exported;
- **options**: ``integrator="implicitfast"``, ``timestep``, gravity ``-z`` of the base (off with
  ``gravity=False``).

Facts relied on (MuJoCo 4.1, measured): a moving body of zero mass is refused at compile time ("mass and
inertia of moving bodies must be larger than mjMINVAL"); site-based ``connect`` and ``weld`` constrain the two
sites to coincide at every configuration (not only at ``qpos0``); a hinge's or slide's rotation or translation is
``qpos - ref`` from the drawn frame.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

from pkpmp.errors import ConfigError, PkpmpError
from pkpmp.mechanism.joints import axes_meet, body_name, joint_axis_local, joint_kind
from pkpmp.mechanism.spherical import spherical_candidates
from pkpmp.outputs import atomic_write
from pkpmp.robot.collision import read_collision_geometry
from pkpmp.robot.description import Robot
from pkpmp.robot.importing import MASSLESS_KG
from pkpmp.validation import number, vector

__all__ = [
    "EXPORT_DEFAULTS",
    "ExportDefaults",
    "MjcfExport",
    "export_mjcf",
    "mujoco_model",
    "mujoco_module",
    "write_mjcf",
]


@dataclass(frozen=True)
class ExportDefaults:
    """The stated values of an export (SI units).

    Attributes:
        timestep: MuJoCo's step [s].
        solref: the equality constraints' ``(timeconst [s], dampratio)``; MuJoCo needs ``timeconst >= 2
            timestep``.
        solimp: the equality constraints' impedance ``(dmin, dmax, width [m], midpoint, power)``.
        default_mass: the mass given to a moving body the description gives none [kg].
        virtual_mass: the mass of each body of a virtual pose chain [kg].
        lag_time: the servo's first-order lag [s] (the fake drives' :class:`~pkpmp.bus.drives.DriveParams`).
        stiffness_ratio: ``k`` of the servo gains (module docstring).
        armature_ratio: each actuated joint's armature (the drive's reflected rotor inertia) as a multiple of the
            inertia it moves at home. A geared drive's is of that order; it also keeps a servo coupled to a light
            crank through a soft closure stable at a 1 ms step (without it the serial-parallel leg example's knee
            rod oscillates without end after a 1 mrad step).
    """

    timestep: float = 0.001
    solref: tuple[float, float] = (0.002, 1.0)
    solimp: tuple[float, float, float, float, float] = (0.99, 0.999, 0.0005, 0.5, 2.0)
    default_mass: float = 0.1
    virtual_mass: float = 1e-6
    lag_time: float = 0.008
    stiffness_ratio: float = 10.0
    armature_ratio: float = 1.0


EXPORT_DEFAULTS = ExportDefaults()


@dataclass(frozen=True)
class MjcfExport:
    """An exported model: its MJCF ``text``, what it assumed (``notes``), and the names it uses."""

    text: str
    notes: tuple[str, ...]
    output_site: str
    reference_site: str
    sensors: tuple[str, str] = ("tool_force", "tool_torque")
    actuators: tuple[str, ...] = field(default_factory=tuple)


def _num(x: Any) -> str:
    return " ".join(f"{float(v):.17g}" for v in np.atleast_1d(np.asarray(x, dtype=float)))


def _quat(R: np.ndarray) -> str:
    q = pin.Quaternion(R)  # x y z w
    return _num([q.w, q.x, q.y, q.z])


def _pose_attrs(el: ET.Element, M: pin.SE3) -> None:
    el.set("pos", _num(M.translation))
    el.set("quat", _quat(M.rotation))


def _joint_value(model: pin.Model, q: np.ndarray, jid: int) -> float:
    j = model.joints[jid]
    if j.nq == 2:  # continuous: (cos, sin)
        return math.atan2(q[j.idx_q + 1], q[j.idx_q])
    return float(q[j.idx_q])


def export_mjcf(
    robot: Robot,
    gravity: bool = True,
    defaults: ExportDefaults = EXPORT_DEFAULTS,
    obstacles: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...] = (),
    payload: float = 0.0,
) -> MjcfExport:
    """The robot as MJCF (module docstring).

    Args:
        obstacles: boxes ``(centre, half sizes)`` [m] in the base frame that the tool touches (the robot's other
            bodies do not collide).
        payload: a mass carried by the tool [kg], a 50 mm solid sphere at the output frame; added after the
            servo gains are set (a payload does not retune the drives).

    Raises:
        PkpmpError: a joint MuJoCo has no equivalent for (the message names it).
        ConfigError: a payload or an obstacle that is not finite, a negative payload, an obstacle of no size.
    """
    payload = number("payload", payload, lo=0.0, hi=1e6, unit="kg")
    for k, (box_centre, box_half) in enumerate(obstacles):
        vector(f"obstacle {k + 1} centre", box_centre, 3, unit="m")
        if min(vector(f"obstacle {k + 1} half sizes", box_half, 3, lo=0.0, unit="m")) <= 0.0:
            raise ConfigError(f"obstacle {k + 1}: half sizes {tuple(box_half)} must all be > 0 m")
    m, d = robot.model, robot.model.createData()
    q = robot.home_q
    pin.forwardKinematics(m, d, q)
    pin.updateFramePlacements(m, d)
    notes: list[str] = []
    held = {m.getJointId(h.joint) for h in robot.held}
    virtual = set(robot.pose_joint_ids)
    platform_joint = m.frames[robot.frame_id(robot.platform)].parentJoint if robot.pose_joint_ids else None
    ranges = {jr.joint: jr for jr in robot.limits.joints}
    actuator_of = {a.joint: a for a in robot.actuators}

    root = ET.Element("mujoco", model=robot.name)
    ET.SubElement(root, "compiler", angle="radian", autolimits="true")
    opt = ET.SubElement(root, "option", timestep=_num(defaults.timestep), integrator="implicitfast")
    opt.set("gravity", "0 0 -9.81" if gravity else "0 0 0")
    default = ET.SubElement(root, "default")
    ET.SubElement(default, "equality", solref=_num(defaults.solref), solimp=_num(defaults.solimp))
    ET.SubElement(default, "geom", contype="0", conaffinity="0", rgba="0.6 0.6 0.65 1")
    ET.SubElement(default, "site", size="0.004", rgba="0.9 0.3 0.2 1")
    world = ET.SubElement(root, "worldbody")
    for k, (box_centre, box_half) in enumerate(obstacles):
        # a rigid surface: contacts as tight as closures
        box = {"name": f"obstacle{k}", "type": "box", "pos": _num(box_centre), "size": _num(box_half)}
        ET.SubElement(world, "geom", {**box, **_OBSTACLE_BITS, "rgba": "0.8 0.5 0.2 0.5", **_rigid(defaults)})
    bodies: dict[int, ET.Element] = {0: world}
    defaulted: list[str] = []
    balls = _ball_triples(robot)
    skipped = {j for a, b, _ in balls.values() for j in (a, b)}
    if balls:
        notes.append(
            f"{len(balls)} chain(s) of three revolutes meeting in a point on massless links exported as one ball joint "
            f"each ({', '.join(m.names[c] for c in balls)}): three hinges in series lock (gimbal), a ball does not"
        )
    for j in range(1, m.njoints):
        if j in skipped:
            continue
        parent = int(m.parents[j])
        if j in balls:
            parent = int(m.parents[balls[j][0]])
        name = body_name(m, j)
        body = ET.SubElement(bodies[parent], "body", name=name)
        _pose_attrs(body, d.oMi[parent].inverse() * d.oMi[j])
        bodies[j] = body
        kind = joint_kind(m, j)
        if j in balls:
            ids = balls[j]
            centre, _ = axes_meet([d.oMi[i].translation for i in ids],
                                  [d.oMi[i].rotation @ joint_axis_local(m, i) for i in ids])  # fmt: skip
            ET.SubElement(body, "joint", name=m.names[j], type="ball", pos=_num(d.oMi[j].inverse().act(centre)))
        elif j not in held:
            if kind in ("revolute", "continuous", "prismatic"):
                jel = ET.SubElement(body, "joint", name=m.names[j], type="slide" if kind == "prismatic" else "hinge")
                jel.set("axis", _num(joint_axis_local(m, j)))
                value = _joint_value(m, q, j)
                jel.set("ref", _num(value))
                a = actuator_of.get(m.names[j])
                jr = ranges.get(m.names[j])
                if a is not None:
                    off = a.offset + a.zero
                    jel.set("range", _num([a.lower - off, a.upper - off]))
                elif jr is not None and jr.limited:
                    jel.set("range", _num([jr.lower, jr.upper]))
            elif kind == "spherical":
                ET.SubElement(body, "joint", name=m.names[j], type="ball")
            else:
                raise PkpmpError(
                    f"{robot.name}: joint {m.names[j]!r} ({m.joints[j].shortname()}) has no MuJoCo equivalent pkpmp "
                    "exports (hinge, slide, ball)"
                )
        inertia = m.inertias[j]
        if j in virtual and j != platform_joint:
            mass, com, I = defaults.virtual_mass, np.zeros(3), np.eye(3) * defaults.virtual_mass * 1e-4
        elif inertia.mass > MASSLESS_KG:
            mass, com, I = inertia.mass, inertia.lever, inertia.inertia
        else:  # a rod through the body's joint, its child joints and its frames
            points = [np.zeros(3)] + [
                m.jointPlacements[c].translation for c in range(1, m.njoints) if m.parents[c] == j
            ]
            points += [f.placement.translation for f in m.frames if f.parentJoint == j]
            P = np.array(points)
            mass, com = defaults.default_mass, P.mean(0)
            length = float(np.max(np.linalg.norm(P[:, None] - P[None], axis=-1)))
            I = np.eye(3) * mass * (0.4 * 0.02**2 + length**2 / 12)
            defaulted.append(name)
        ET.SubElement(body, "inertial", pos=_num(com), mass=_num(mass), fullinertia=_num(
            [I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]]))  # fmt: skip
    if defaulted:
        notes.append(
            f"no inertia (or under {MASSLESS_KG:g} kg) in the description for {len(defaulted)} moving bodies "
            f"({', '.join(defaulted[:4])}"
            + (", ..." if len(defaulted) > 4 else "")
            + f"): {defaults.default_mass:g} kg each, a 20 mm rod through the body's joint, child joints and frames"
        )
    if virtual:
        notes.append(
            f"the virtual pose chain ({', '.join(m.names[j] for j in robot.pose_joint_ids)}) is kept as joints on "
            f"bodies of {defaults.virtual_mass:g} kg"
        )
    if robot.limits.balls:
        notes.append("ball-joint cones are not MuJoCo limits (pkpmp checks them): the ball joints are free")

    notes.extend(_collision_geoms(robot, root, bodies, skipped, defaults))

    # sites: closure frames, the output and its reference
    sites: dict[str, str] = {}

    def site(frame: str) -> str:
        if frame not in sites:
            f = m.frames[robot.frame_id(frame)]
            name = f"site_{frame}"
            el = ET.SubElement(bodies[f.parentJoint], "site", name=name)
            _pose_attrs(el, f.placement)
            sites[frame] = name
        return sites[frame]

    equality = ET.SubElement(root, "equality")
    for c in robot.closures:
        ET.SubElement(equality, "connect" if c.kind == "3d" else "weld", name=c.name, site1=site(c.frame_a),
                      site2=site(c.frame_b))  # fmt: skip
    task = robot.task
    out_site, ref_site = site(task.frame), site(task.reference)
    fo = m.frames[robot.frame_id(task.frame)]
    tool = ET.SubElement(bodies[fo.parentJoint], "body", name="tool")
    _pose_attrs(tool, fo.placement)
    tool_inertial = ET.SubElement(tool, "inertial", pos="0 0 0", mass=_num(1e-3), diaginertia=_num([1e-8] * 3))
    ET.SubElement(tool, "site", name="tool_site")
    ET.SubElement(tool, "geom", {"name": "tool_geom", "type": "sphere", "size": "0.01", **_ROBOT_BITS,
                  "rgba": "0.2 0.6 0.9 1", **_rigid(defaults)})  # fmt: skip

    # servos (gains set below, once the model's inertia is known)
    act = ET.SubElement(root, "actuator")
    servos = []
    for a, dl in zip(robot.actuators, robot.limits.drives):
        el = ET.SubElement(act, "general", name=f"servo_{a.joint}", joint=a.joint, gaintype="fixed",
                           biastype="affine")  # fmt: skip
        el.set("ctrlrange", _num([a.lower, a.upper]))
        if math.isfinite(dl.effort):
            el.set("forcerange", _num([-dl.effort, dl.effort]))
        servos.append((el, a.offset + a.zero))
    sensor = ET.SubElement(root, "sensor")
    ET.SubElement(sensor, "force", name="tool_force", site="tool_site")
    ET.SubElement(sensor, "torque", name="tool_torque", site="tool_site")
    ET.indent(root)
    m_eff = _actuator_inertia(ET.tostring(root, encoding="unicode"), [a.joint for a in robot.actuators])
    joints = {el.get("name"): el for el in root.iter("joint")}
    for (el, off), a, inertia in zip(servos, robot.actuators, m_eff):
        armature = defaults.armature_ratio * inertia
        joints[a.joint].set("armature", _num(armature))
        kv = (inertia + armature) * defaults.stiffness_ratio / defaults.lag_time
        kp = kv / defaults.lag_time
        el.set("gainprm", _num(kp))
        el.set("biasprm", _num([-kp * off, -kp, -kv]))
    for a, dl, inertia in zip(robot.actuators, robot.limits.drives, m_eff):
        accel = dl.effort / (inertia * (1.0 + defaults.armature_ratio))
        if accel < 1.0:  # the drive can hardly move what the description says it carries
            unit = ("N", "kg", "m/s^2") if a.kind == "prismatic" else ("N m", "kg m^2", "rad/s^2")
            notes.append(
                f"actuator {a.joint}: its effort limit {dl.effort:g} {unit[0]} accelerates the {inertia:.3g} {unit[1]} "
                f"it moves at home (with armature) by only {accel:.3g} {unit[2]}: the plant's servo saturates (check "
                "the description's masses and effort limits)"
            )
    heavy = [(body_name(m, j), m.inertias[j].mass) for j in range(1, m.njoints) if m.inertias[j].mass > 1e3]
    if heavy:
        notes.append("the description gives " + ", ".join(f"{n} {w:.3g} kg" for n, w in heavy[:4])
                     + " (exported as given; a CAD density in the wrong unit?)")  # fmt: skip
    notes.append(
        f"servos: first-order lag {defaults.lag_time * 1e3:g} ms for the inertia each actuator moves at home "
        f"({' '.join(f'{x:.3g}' for x in m_eff)} kg or kg m^2) plus the drive's armature "
        f"({defaults.armature_ratio:g} x that); kv = m k / tau, kp = kv / tau, k = {defaults.stiffness_ratio:g}"
    )
    if payload > 0.0:
        mass = 1e-3 + payload
        tool_inertial.set("mass", _num(mass))
        tool_inertial.set("diaginertia", _num([1e-8 + 0.4 * payload * 0.025**2] * 3))
        notes.append(f"payload {payload:g} kg at the output frame (a 50 mm sphere), not in the servo gains")
    header = f"<!-- {robot.name} exported by pkpmp (geometry {robot.geometry_hash}) at its assembled home -->\n"
    return MjcfExport(header + ET.tostring(root, encoding="unicode") + "\n", tuple(notes), out_site, ref_site,
                      actuators=tuple(el.get("name", "") for el, _ in servos))  # fmt: skip


#: the collision bits: the robot's geoms (and the tool's) collide with obstacles only
_ROBOT_BITS = {"contype": "2", "conaffinity": "0"}
_OBSTACLE_BITS = {"contype": "1", "conaffinity": "2"}
_MESH_FORMATS = (".stl", ".obj", ".msh")


def _rigid(defaults: ExportDefaults) -> dict[str, str]:
    """A geom's contact as tight as the closures (the export's ``solref`` / ``solimp``)."""
    return {"solref": _num(defaults.solref), "solimp": _num(defaults.solimp)}


def _collision_geoms(
    robot: Robot, root: ET.Element, bodies: dict[int, ET.Element], skipped: set[int], defaults: ExportDefaults
) -> list[str]:
    """The description's own ``<collision>`` geometry (:func:`~pkpmp.robot.collision.read_collision_geometry`) as
    geoms on their bodies: box, cylinder, sphere and capsule as MuJoCo primitives, a mesh (STL, OBJ) as a mesh asset
    (MuJoCo collides with its convex hull); they touch obstacles, not each other. Returns the notes."""
    import coal  # type: ignore[import-untyped]  # coal 3.0 ships no stubs

    geometry = read_collision_geometry(robot.model, robot.urdf_xml, robot.source)
    notes = [n.replace("; generated capsules are used for those links", " (not exported)") for n in geometry.notes]
    left_out: list[str] = []
    meshes = 0
    asset = None
    for k, o in enumerate(geometry.model.geometryObjects):
        g, body = o.geometry, bodies.get(o.parentJoint) if o.parentJoint not in skipped else None
        attrs: dict[str, str] = {}
        if isinstance(g, coal.Box):
            attrs = {"type": "box", "size": _num(g.halfSide)}
        elif isinstance(g, coal.Sphere):
            attrs = {"type": "sphere", "size": _num(g.radius)}
        elif isinstance(g, coal.Cylinder | coal.Capsule):
            attrs = {"type": "cylinder" if isinstance(g, coal.Cylinder) else "capsule",
                     "size": _num([g.radius, g.halfLength])}  # fmt: skip
        elif o.meshPath and o.meshPath.lower().endswith(_MESH_FORMATS):
            if asset is None:
                asset = ET.Element("asset")
                root.insert(list(root).index(root.find("worldbody")), asset)  # type: ignore[arg-type]
            name = f"collision_mesh{k}"
            ET.SubElement(asset, "mesh", name=name, file=o.meshPath, scale=_num(o.meshScale))
            attrs = {"type": "mesh", "mesh": name}
            meshes += 1
        if body is None or not attrs:
            left_out.append(f"{o.name} ({'on a merged ball link' if body is None else type(g).__name__})")
            continue
        el = ET.SubElement(body, "geom", {"name": f"collision_{k}_{o.name}", **attrs, **_ROBOT_BITS,
                           "rgba": "0.5 0.7 0.5 0.6", **_rigid(defaults)})  # fmt: skip
        _pose_attrs(el, o.placement)
    if geometry.links:
        notes.append(
            f"the description's collision geometry on {', '.join(geometry.links)} as geoms that touch obstacles"
            + (f" ({meshes} mesh(es): MuJoCo collides with their convex hulls)" if meshes else "")
        )
    if left_out:
        notes.append(f"collision geometry not exported: {', '.join(left_out)}")
    return notes


def _ball_triples(robot: Robot) -> dict[int, tuple[int, int, int]]:
    """Third joint -> the three joints of each chain of revolutes meeting in a point whose first two links are
    massless and carry no frame pkpmp uses (a CAD ball joint), with no actuator, held or pose-chain joint among
    them."""
    m = robot.model
    used = {robot.frame_id(f) for c in robot.closures for f in (c.frame_a, c.frame_b)}
    used |= {robot.frame_id(o.frame) for o in robot.outputs} | {robot.frame_id(o.reference) for o in robot.outputs}
    fixed = {a.joint for a in robot.actuators} | {h.joint for h in robot.held}
    fixed |= {m.names[j] for j in robot.pose_joint_ids}  # the virtual pose chain stays as it is
    out = {}
    for group in spherical_candidates(m):
        ids = tuple(m.getJointId(n) for n in group)
        if fixed.intersection(group) or any(m.inertias[j].mass > MASSLESS_KG for j in ids[:2]):
            continue
        if any(m.frames[f].parentJoint in ids[:2] for f in used):
            continue
        out[ids[2]] = ids
    return out


def _actuator_inertia(text: str, joints: list[str]) -> np.ndarray:
    """``(n_act,)`` the closed mechanism's inertia at ``qpos0`` seen by each actuator joint: a unit generalized force
    on that joint alone, gravity off, no actuator force, no contact (an obstacle at home is not the mechanism's
    inertia): ``1 / qacc`` of that joint (constrained forward dynamics)."""
    mujoco = mujoco_module()
    model = mujoco.MjModel.from_xml_string(text)
    model.opt.gravity[:] = 0.0
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_ACTUATION | mujoco.mjtDisableBit.mjDSBL_CONTACT
    data = mujoco.MjData(model)
    out = np.empty(len(joints))
    for k, name in enumerate(joints):
        mujoco.mj_resetData(model, data)
        dof = model.jnt_dofadr[model.joint(name).id]
        data.qfrc_applied[dof] = 1.0
        mujoco.mj_forward(model, data)
        out[k] = 1.0 / data.qacc[dof] if data.qacc[dof] > 0 else math.inf
    if not np.all(np.isfinite(out)):
        raise PkpmpError(f"the exported model does not move actuator(s) {joints}: check the closures")
    return out


def mujoco_module() -> Any:
    """The ``mujoco`` package, or a :class:`~pkpmp.errors.PkpmpError` saying what to install."""
    try:
        import mujoco
    except ImportError:
        raise PkpmpError('MuJoCo is not installed: pip install "pkpmp[sim]" (or pip install mujoco)') from None
    return mujoco


def mujoco_model(export: MjcfExport) -> Any:
    """The compiled ``mujoco.MjModel`` of an export.

    Raises:
        PkpmpError: MuJoCo is not installed (``pip install "pkpmp[sim]"``) or refuses the model.
    """
    mujoco = mujoco_module()
    try:
        return mujoco.MjModel.from_xml_string(export.text)
    except ValueError as e:
        raise PkpmpError(f"MuJoCo refuses the exported model: {str(e).splitlines()[0]}") from None


def write_mjcf(export: MjcfExport, path: Any, force: bool = False) -> None:
    """Write an export atomically (a file pkpmp did not write is not replaced without ``force``)."""
    with atomic_write(path, force=force) as f:
        f.write(export.text)
