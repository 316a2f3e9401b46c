"""The mechanism layer: Pinocchio maths of closed-loop mechanisms, knowing nothing of files or of ``Robot``.

- :mod:`~pkpmp.mechanism.coordinates`: task coordinate names, angular flags, units, ``SE3 -> [t, rpy]``;
- :mod:`~pkpmp.mechanism.joints`: joint kinds, axes, where axes meet;
- :mod:`~pkpmp.mechanism.spherical`: revolute triples merged into spherical joints;
- :mod:`~pkpmp.mechanism.closures`: 3-D and 6-D closures, their residuals and Jacobians;
- :mod:`~pkpmp.mechanism.mechanism`: :class:`Mechanism` (closures + task + actuators, Newton, ``J_inv`` by the
  implicit function theorem, mobility);
- :mod:`~pkpmp.mechanism.analysis`: null spaces, independent actuators, loops, continuation;
- :mod:`~pkpmp.mechanism.linalg`: independent rows (Gram-Schmidt), null spaces, conditioning of ``J_inv``;
- :mod:`~pkpmp.mechanism.sampling`: corners and seeded samples of a box.

Layers above: :mod:`pkpmp.robot` (files -> descriptions), :mod:`pkpmp.kinematics` and up.
"""

from pkpmp.mechanism.closures import ClosureSpec
from pkpmp.mechanism.coordinates import TASK_COORDINATES, angular_mask, is_angular, pose_vector
from pkpmp.mechanism.mechanism import Mechanism, Mobility, Solution

__all__ = [
    "TASK_COORDINATES",
    "ClosureSpec",
    "Mechanism",
    "Mobility",
    "Solution",
    "angular_mask",
    "is_angular",
    "pose_vector",
]
