"""Task coordinates: their names, which are angles, and the pose of one frame in another as a task vector.

A pose is ``[x, y, z, roll, pitch, yaw]`` [m, m, m, rad, rad, rad] with ``R = Rz(yaw) Ry(pitch) Rx(roll)``
(ROS, URDF ``rpy`` and ``pin.rpy`` agree); a task is a subset of these coordinates, always in this order.
Every module asks this one for the names, the angular flags, the units and the ``SE3 -> [t, rpy]`` map.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import pinocchio as pin

__all__ = [
    "ANGULAR",
    "COORDINATE_AXIS",
    "POSE_CHAIN_ORDER",
    "TASK_COORDINATES",
    "TRANSLATIONS",
    "angular_mask",
    "bare",
    "coordinate_unit",
    "is_angular",
    "place_points",
    "pose_vector",
]

#: the task coordinates a mechanism may use, in this order: ``[x, y, z, roll, pitch, yaw]``
TASK_COORDINATES: tuple[str, ...] = ("x", "y", "z", "roll", "pitch", "yaw")
#: the translations among them [m]
TRANSLATIONS: tuple[str, ...] = TASK_COORDINATES[:3]
#: the angles among them [rad]
ANGULAR: tuple[str, ...] = TASK_COORDINATES[3:]
#: the tree order of a virtual pose chain's joints: translations, then yaw, pitch, roll, so that the platform
#: rotation is ``Rz(yaw) Ry(pitch) Rx(roll)``
POSE_CHAIN_ORDER: tuple[str, ...] = ("x", "y", "z", "yaw", "pitch", "roll")
#: the unit axis each coordinate moves along (translations) or about (angles), in the reference frame
COORDINATE_AXIS: dict[str, tuple[int, int, int]] = {
    "x": (1, 0, 0),
    "y": (0, 1, 0),
    "z": (0, 0, 1),
    "roll": (1, 0, 0),
    "pitch": (0, 1, 0),
    "yaw": (0, 0, 1),
}


def bare(name: str) -> str:
    """The coordinate of a task coordinate's name: ``foot1.z -> z`` (a stacked task names its coordinates
    ``FRAME.COORD``), ``z -> z``."""
    return name.rpartition(".")[2]


def is_angular(name: str) -> bool:
    """Whether task coordinate ``name`` (``COORD`` or ``FRAME.COORD``) is an angle [rad] (roll, pitch, yaw)
    rather than a length [m]."""
    return bare(name) in ANGULAR


def angular_mask(names: Iterable[str]) -> np.ndarray:
    """``(n,)`` bool: which of the task coordinates ``names`` are angles."""
    return np.array([is_angular(n) for n in names], dtype=bool)


def coordinate_unit(name: str) -> str:
    """``"rad"`` for an angle, ``"m"`` for a translation."""
    return "rad" if is_angular(name) else "m"


def pose_vector(M: pin.SE3) -> np.ndarray:
    """``(6,)`` ``[x, y, z, roll, pitch, yaw]`` of a placement (e.g. ``refMout``, the output in the reference)."""
    return np.concatenate([M.translation, pin.rpy.matrixToRpy(M.rotation)])


def place_points(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``t + R P``: points ``(n, 3)`` rigid with a body, placed by poses ``(..., 3 | 6)`` [m]; ``(..., n, 3)``.

    A 3-vector pose is a translation (``R = I``); a 6-vector one turns the points by ``R = Rz Ry Rx`` of
    its angles first (``pin.rpy.rpyToMatrix``, one call per pose).
    """
    pose = np.asarray(pose, dtype=float)
    points = np.asarray(points, dtype=float)
    flat = pose.reshape(-1, pose.shape[-1])
    if pose.shape[-1] == 3:
        out = points[None] + flat[:, None, :]
    else:
        out = np.stack([points @ pin.rpy.rpyToMatrix(T[3:]).T + T[:3] for T in flat])
    return out.reshape(*pose.shape[:-1], len(points), 3)
