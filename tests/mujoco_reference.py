"""MuJoCo as an independent reference for the MJCF pkpmp reads: the same configuration in both, the
positions of every named body and site compared.

The mapping between the two configurations is by joint name: a hinge or slide value is the same number
(Pinocchio's MJCF parser honours ``ref``, so pkpmp's ``q`` is MuJoCo's ``qpos``); a ball joint's
quaternion is MuJoCo's ``w x y z`` as Pinocchio's ``x y z w`` (pkpmp writes a ball joint as three
revolutes about the joint frame's axes and merges them into one spherical joint at the same place). A
free joint pkpmp fixes at the start configuration's pose, so MuJoCo is given that pose for it.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin

mujoco = __import__("pytest").importorskip("mujoco")


def without_meshes(text: str) -> str:
    """The MJCF text with its mesh assets and mesh geoms removed: MuJoCo needs the mesh files to load a
    model, kinematics does not."""
    root = ET.fromstring(text)
    for parent in list(root.iter()):
        for child in [c for c in parent if c.tag == "mesh" or (c.tag == "geom" and c.get("mesh") is not None)]:
            parent.remove(child)
    for default in root.iter("default"):  # a default geom of type mesh would now have no mesh
        for g in default.findall("geom"):
            if g.get("type") == "mesh":
                g.set("type", "sphere")
    for g in root.iter("geom"):
        if g.get("type") == "mesh":
            g.set("type", "sphere")
            g.set("size", "0.001")
    return ET.tostring(root, encoding="unicode")


def load(text: str) -> tuple[mujoco.MjModel, mujoco.MjData]:
    m = mujoco.MjModel.from_xml_string(text)
    return m, mujoco.MjData(m)


def joint_qpos(m: mujoco.MjModel) -> dict[str, slice]:
    """Each named joint's slice of ``qpos``."""
    sizes = {mujoco.mjtJoint.mjJNT_FREE: 7, mujoco.mjtJoint.mjJNT_BALL: 4}
    out = {}
    for j in range(m.njnt):
        adr = int(m.jnt_qposadr[j])
        out[mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)] = slice(adr, adr + sizes.get(int(m.jnt_type[j]), 1))
    return out


def pinocchio_q(model: pin.Model, m: mujoco.MjModel, qpos: np.ndarray) -> np.ndarray:
    """pkpmp's configuration of MuJoCo's ``qpos`` (joints pkpmp does not have: free joints, mimic joints,
    are left out)."""
    q = pin.neutral(model)
    where = joint_qpos(m)
    for j in range(1, model.njoints):
        name, jm = model.names[j], model.joints[j]
        if name not in where or jm.nq == 0:
            continue
        v = qpos[where[name]]
        if jm.nq == 4:
            q[jm.idx_q : jm.idx_q + 4] = [v[1], v[2], v[3], v[0]]
        elif jm.nq == 2:  # a continuous joint: (cos, sin)
            q[jm.idx_q : jm.idx_q + 2] = [np.cos(v[0]), np.sin(v[0])]
        else:
            q[jm.idx_q] = v[0]
    return q


def seeded_qpos(m: mujoco.MjModel, rng: np.random.Generator, base: np.ndarray | None = None) -> np.ndarray:
    """A configuration near ``base`` (default ``qpos0``): hinges and slides moved by up to 0.5 rad / 20 mm,
    balls turned by up to 0.5 rad; free joints kept."""
    qpos = (m.qpos0 if base is None else base).copy()
    for j in range(m.njnt):
        adr, kind = int(m.jnt_qposadr[j]), int(m.jnt_type[j])
        if kind == mujoco.mjtJoint.mjJNT_HINGE:
            qpos[adr] += rng.uniform(-0.5, 0.5)
        elif kind == mujoco.mjtJoint.mjJNT_SLIDE:
            qpos[adr] += rng.uniform(-0.02, 0.02)
        elif kind == mujoco.mjtJoint.mjJNT_BALL:
            turn = pin.Quaternion(pin.exp3(rng.uniform(-0.5, 0.5, 3)))
            base_q = pin.Quaternion(qpos[adr], *qpos[adr + 1 : adr + 4])
            out = base_q * turn
            qpos[adr : adr + 4] = [out.w, out.x, out.y, out.z]
    return qpos


def frame_errors(model: pin.Model, m: mujoco.MjModel, qpos: np.ndarray) -> dict[str, float]:
    """``name -> |p_pkpmp - p_mujoco|`` [m] of every named body and site of the MJCF at ``qpos``, after
    ``mj_kinematics`` there and Pinocchio's forward kinematics at the same configuration."""
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(m, d)
    data = model.createData()
    pin.framesForwardKinematics(model, data, pinocchio_q(model, m, qpos))
    out = {}
    for kind, count, pos in (
        (mujoco.mjtObj.mjOBJ_BODY, m.nbody, d.xpos),
        (mujoco.mjtObj.mjOBJ_SITE, m.nsite, d.site_xpos),
    ):
        for i in range(count):
            name = mujoco.mj_id2name(m, kind, i)
            if name and name != "world" and model.existFrame(name):
                out[name] = float(np.linalg.norm(data.oMf[model.getFrameId(name)].translation - pos[i]))
    return out


def body_pose(m: mujoco.MjModel, qpos: np.ndarray, name: str) -> pin.SE3:
    """The world placement MuJoCo gives body ``name`` at ``qpos``."""
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(m, d)
    b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
    return pin.SE3(d.xmat[b].reshape(3, 3).copy(), d.xpos[b].copy())


def qpos_of(model: pin.Model, m: mujoco.MjModel, q: np.ndarray, base: np.ndarray | None = None) -> np.ndarray:
    """MuJoCo's ``qpos`` of pkpmp's configuration ``q`` (joints pkpmp does not have taken from ``base``,
    default ``qpos0``)."""
    qpos = (m.qpos0 if base is None else base).copy()
    where = joint_qpos(m)
    for j in range(1, model.njoints):
        name, jm = model.names[j], model.joints[j]
        if name not in where or jm.nq == 0:
            continue
        s = where[name]
        if jm.nq == 4:
            x, y, z, w = q[jm.idx_q : jm.idx_q + 4]
            qpos[s] = [w, x, y, z]
        elif jm.nq == 2:
            qpos[s.start] = np.arctan2(q[jm.idx_q + 1], q[jm.idx_q])
        else:
            qpos[s.start] = q[jm.idx_q]
    return qpos
