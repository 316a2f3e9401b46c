"""The 3-D scene of an assembled mechanism, and of a trajectory, as meshcat drawing commands.

Why meshcat: Pinocchio ships a meshcat visualizer, and meshcat's viewer is one JavaScript file (three.js,
msgpack, dat.gui) that runs from a self-contained HTML page with no server and no network -- what an offline
report needs. viser needs its server at view time. pkpmp records meshcat's commands without its ZMQ server
(:class:`_Recorder`) and writes them into the page (:mod:`pkpmp.viewer.page`).

What is drawn, in the frame of each Pinocchio joint (so an animation only moves joint frames):

- every joint of the mechanism as a sphere (actuated: orange; passive: grey; a prismatic joint as a box
  along its axis), every link as a cylinder from its joint to the next joints, the closure frames on it and
  the output frame; a pose chain's virtual joints are not drawn (their links have no length);
- each closure frame as a small red sphere, the output frame and the base as axis triads;
- with a trajectory: the output point's path coloured by the conditioning of ``J_inv`` along it (red
  near-singular, green well-conditioned), the reference's path (grey, FK of the reference) and the target
  (a blue sphere); play, pause and a time slider are meshcat's "Animations" controls.

Visual meshes (STL, OBJ, DAE) are drawn, translucent over the skeleton, where their files are found
(``package://`` names beside the description); the ones that are not (the Gepetto files ship none) are
counted in one warning and the simple shapes stand for them.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import pinocchio as pin

with warnings.catch_warnings():  # meshcat's server module uses a pyzmq API pyzmq deprecates; pkpmp uses no server
    warnings.simplefilter("ignore", DeprecationWarning)
    import meshcat
    import meshcat.animation
    import meshcat.geometry as g
    import meshcat.transformations as tf
    import umsgpack

from pkpmp.errors import PkpmpWarning
from pkpmp.mechanism.joints import joint_axis_local, joint_kind
from pkpmp.robot.description import Robot

__all__ = ["animate", "robot_scene"]

_ORANGE, _GREY, _RED, _BLUE, _DARK = 0xE08020, 0x9AA0A8, 0xD02020, 0x2050D0, 0x505860


class _Recorder:
    """A meshcat "window" that keeps the packed commands instead of sending them to a server."""

    def __init__(self) -> None:
        self.commands: list[bytes] = []

    def send(self, command: Any) -> None:
        self.commands.append(umsgpack.packb(command.lower()))


def _joint_frames(robot: Robot, q: np.ndarray) -> list[pin.SE3]:
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, q)
    return [data.oMi[j].copy() for j in range(robot.model.njoints)]


def _cylinder(node: Any, a: np.ndarray, b: np.ndarray, radius: float, color: int) -> None:
    d = b - a
    length = float(np.linalg.norm(d))
    if length < 1e-6:
        return
    y = d / length  # meshcat (three.js) cylinders lie along their y axis
    axis = np.cross([0.0, 1.0, 0.0], y)
    angle = float(np.arctan2(np.linalg.norm(axis), y[1]))
    R = tf.rotation_matrix(angle, axis) if np.linalg.norm(axis) > 1e-12 else tf.rotation_matrix(
        0.0 if y[1] > 0 else np.pi, [1.0, 0.0, 0.0])  # fmt: skip
    R[:3, 3] = (a + b) / 2
    node.set_object(g.Cylinder(length, radius), g.MeshLambertMaterial(color=color))
    node.set_transform(R)


def _triad(node: Any, size: float) -> None:
    pts = np.array([[0, 0, 0], [size, 0, 0], [0, 0, 0], [0, size, 0], [0, 0, 0], [0, 0, size]], dtype=float).T
    colors = np.array([[1, 0, 0], [1, 0, 0], [0, 0.7, 0], [0, 0.7, 0], [0, 0, 1], [0, 0, 1]], dtype=float).T
    node.set_object(g.LineSegments(g.PointsGeometry(pts, color=colors), g.LineBasicMaterial(vertexColors=True,
                                                                                            linewidth=3)))  # fmt: skip


def robot_scene(robot: Robot, q: np.ndarray | None = None, path: dict[str, Any] | None = None) -> Any:
    """The meshcat visualizer that recorded the drawing commands of ``robot`` at configuration ``q`` (default:
    home), in ``vis.window.commands`` (:func:`animate` adds an animation to it).

    Args:
        path: optional ``{"output": (N, k, 3), "conditioning": (N,), "reference": (M, k, 3), "target": (k, 3)}``
            for the ``k`` outputs (``(N, 3)``... for one), in the base frame [m], drawn as described in the module
            docstring.
    """
    model = robot.model
    q = robot.home_q if q is None else q
    rec = _Recorder()
    vis = meshcat.Visualizer(window=rec)
    frames = _joint_frames(robot, q)
    pts = np.array([M.translation for M in frames[1:]] or [np.zeros(3)])
    size = float(max(np.ptp(pts, axis=0).max(), 0.05))
    centre = (pts.max(0) + pts.min(0)) / 2
    r = 0.012 * size
    virtual = set(robot.pose_joint_ids)
    actuated = set(robot.actuator_joint_ids)
    task_fids = [robot.frame_id(o.frame) for o in robot.outputs]
    closure_fids = {robot.frame_id(n) for c in robot.closures for n in (c.frame_a, c.frame_b)}
    root = vis["pkpmp"]
    root.set_transform(tf.translation_matrix(-centre))
    _triad(root["base"], 0.15 * size)
    for j in range(1, model.njoints):
        node = root["robot"][f"j{j}"]
        node.set_transform(frames[j].homogeneous)
        ends = [model.jointPlacements[c].translation for c in range(1, model.njoints) if model.parents[c] == j]
        ends += [f.placement.translation for fid, f in enumerate(model.frames)
                 if f.parentJoint == j and (fid in closure_fids or fid in task_fids)]  # fmt: skip
        if j not in virtual:
            kind = joint_kind(model, j)
            color = _ORANGE if j in actuated else _GREY
            if kind == "prismatic":
                node["joint"].set_object(g.Box([3.0 * r, 3.0 * r, 3.0 * r]), g.MeshLambertMaterial(color=color))
            else:
                node["joint"].set_object(g.Sphere(1.8 * r), g.MeshLambertMaterial(color=color))
        link_from_origin = j not in virtual or any(j == model.frames[t].parentJoint for t in task_fids)
        for k, end in enumerate(ends):
            if link_from_origin:
                _cylinder(node[f"link{k}"], np.zeros(3), np.asarray(end), r, _DARK)
        for c in range(1, model.njoints):  # a prismatic child: its cylinder is the link to it, drawn thick
            if model.parents[c] == j and c not in virtual and joint_kind(model, c) == "prismatic":
                Mc = model.jointPlacements[c]
                axis = Mc.rotation @ joint_axis_local(model, c)
                start = Mc.translation - min(float(np.linalg.norm(Mc.translation)), 0.3 * size) * axis
                _cylinder(node[f"barrel{c}"], start, Mc.translation, 2.2 * r, _GREY)
        if joint_kind(model, j) == "prismatic" and j not in virtual:  # its rod, sliding out of the barrel
            i = robot.actuator_joint_ids.index(j) if j in actuated else None
            travel = float(robot.stroke_upper[i] - robot.stroke_lower[i]) if i is not None else 0.1 * size
            ax = joint_axis_local(model, j)
            _cylinder(node["rod"], -min(travel, 0.3 * size) * ax, np.zeros(3), 1.2 * r, _DARK)
    for fid in closure_fids:
        f = model.frames[fid]
        node = root["robot"][f"j{f.parentJoint}"][f"closure_{f.name}"]
        node.set_object(g.Sphere(1.3 * r), g.MeshLambertMaterial(color=_RED))
        node.set_transform(f.placement.homogeneous)
    for k, fid in enumerate(task_fids):
        f = model.frames[fid]
        out = root["robot"][f"j{f.parentJoint}"]["output" if k == 0 else f"output{k}"]
        out.set_transform(f.placement.homogeneous)
        _triad(out, 0.12 * size)
    if path is not None:
        _draw_path(root["path"], path, r)
    vis["/Cameras/default"].set_transform(tf.translation_matrix([0.0, 0.0, 0.0]))
    vis["/Cameras/default/rotated/<object>"].set_property("position", [1.6 * size, 0.9 * size, 1.2 * size])
    vis["/Grid"].set_property("visible", False)
    vis["/Axes"].set_property("visible", False)
    meshes, missing = _visual_meshes(robot)
    for k, (joint, M, file, scale) in enumerate(meshes):
        node = root["robot"][f"j{joint}"][f"mesh{k}"]
        reader = {".stl": g.StlMeshGeometry, ".obj": g.ObjMeshGeometry, ".dae": g.DaeMeshGeometry}[file.suffix.lower()]
        node.set_object(reader.from_file(str(file)), g.MeshLambertMaterial(color=0xC8CCD4, opacity=0.55,
                                                                            transparent=True))  # fmt: skip
        node.set_transform(M.homogeneous @ np.diag([*scale, 1.0]))
    if missing:
        warnings.warn(f"{robot.name}: {len(missing)} of {len(missing) + len(meshes)} visual mesh files not found "
                      f"(first: {missing[0]}): drawn as simple shapes", PkpmpWarning, stacklevel=2)  # fmt: skip
    return vis


def _visual_meshes(robot: Robot) -> tuple[list, list[str]]:
    """The description's visual meshes that exist on disk ``(joint, placement in the joint frame, file, scale)``,
    and the file names that do not (``package://`` names are looked for beside the description)."""
    import xml.etree.ElementTree as ET
    from pathlib import Path

    folder = Path(robot.source.split(" + ")[0]).parent if ":" not in robot.source.split("/")[0] else None
    found, missing = [], []
    for link in ET.fromstring(robot.urdf_xml).findall("link"):
        fid = robot.frame_id(link.get("name", ""))
        for visual in link.findall("visual"):
            mesh = visual.find("geometry/mesh")
            if mesh is None or fid < 0:
                continue
            name = mesh.get("filename", "")
            rel = name.split("://", 1)[-1]
            tries = [] if folder is None else [folder / rel, folder / Path(rel).name, *(
                [folder / Path(*Path(rel).parts[1:])] if len(Path(rel).parts) > 1 else [])]  # fmt: skip
            file = next((t for t in tries if t.is_file() and t.suffix.lower() in (".stl", ".obj", ".dae")), None)
            if file is None:
                missing.append(name)
                continue
            o = visual.find("origin")
            xyz = [float(v) for v in (o.get("xyz", "0 0 0") if o is not None else "0 0 0").split()]
            rpy = [float(v) for v in (o.get("rpy", "0 0 0") if o is not None else "0 0 0").split()]
            scale = [float(v) for v in mesh.get("scale", "1 1 1").split()]
            f = robot.model.frames[fid]
            found.append((f.parentJoint, f.placement * pin.SE3(pin.rpy.rpyToMatrix(*rpy), np.array(xyz)), file, scale))
    return found, missing


def _draw_path(node: Any, path: dict[str, Any], r: float) -> None:
    out = np.asarray(path["output"], dtype=float)
    out = out[:, None] if out.ndim == 2 else out  # (N, k, 3): k outputs
    c = np.asarray(path.get("conditioning", np.ones(len(out))), dtype=float)
    c = np.clip(c / max(float(np.nanmax(c)), 1e-12), 0.0, 1.0)
    col = np.repeat(np.column_stack([1 - c, c, 0.2 * np.ones_like(c)]), 2, axis=0)[1:-1].T
    ref = path.get("reference")
    ref = None if ref is None else np.asarray(ref, dtype=float)
    ref = ref[:, None] if ref is not None and ref.ndim == 2 else ref
    target = path.get("target")
    target = None if target is None else np.asarray(target, dtype=float).reshape(-1, 3)
    for k in range(out.shape[1]):
        suffix = "" if k == 0 else str(k)
        if len(out) >= 2:
            seg = np.repeat(out[:, k], 2, axis=0)[1:-1].T  # consecutive pairs
            node[f"output{suffix}"].set_object(g.LineSegments(g.PointsGeometry(seg, color=col),
                                               g.LineBasicMaterial(vertexColors=True, linewidth=4)))  # fmt: skip
        if ref is not None and len(ref) >= 2:
            seg = np.repeat(ref[:, k], 2, axis=0)[1:-1].T
            node[f"reference{suffix}"].set_object(g.LineSegments(g.PointsGeometry(seg),
                                                  g.LineBasicMaterial(color=0x888888)))  # fmt: skip
        if target is not None:
            node[f"target{suffix}"].set_object(g.Sphere(2.2 * r), g.MeshLambertMaterial(color=_BLUE, opacity=0.7,
                                                                                        transparent=True))  # fmt: skip
            node[f"target{suffix}"].set_transform(tf.translation_matrix(target[k]))


def animate(robot: Robot, vis: Any, configurations: np.ndarray, fps: float = 30.0) -> None:
    """Record an animation of the joint frames through ``configurations (N, nq)``, ``fps`` frames a second."""
    anim = meshcat.animation.Animation(default_framerate=fps)
    for k, q in enumerate(configurations):
        frames = _joint_frames(robot, q)
        with anim.at_frame(vis, k) as frame:
            for j in range(1, robot.model.njoints):
                frame["pkpmp"]["robot"][f"j{j}"].set_transform(frames[j].homogeneous)
    vis.set_animation(anim, play=False, repetitions=0)
