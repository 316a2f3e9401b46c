"""Robot descriptions: files in their formats -> one immutable :class:`Robot`; design generators.

Below it the mechanism layer (:mod:`pkpmp.mechanism`); nothing here imports kinematics or anything above.
"""

from pkpmp.robot import designs
from pkpmp.robot.block import parse_robot
from pkpmp.robot.description import Actuator, Closure, HeldJoint, Inferred, Leg, Robot, Task
from pkpmp.robot.loader import load_robot

__all__ = [
    "Actuator",
    "Closure",
    "HeldJoint",
    "Inferred",
    "Leg",
    "Robot",
    "Task",
    "designs",
    "load_robot",
    "parse_robot",
]
