"""Robot descriptions: dataclasses, the URDF + ``pkpmp`` block loader, and design generators."""

from pkpmp.robot import designs
from pkpmp.robot.description import Actuator, Closure, Leg, Robot
from pkpmp.robot.loader import load_robot, parse_robot

__all__ = ["Actuator", "Closure", "Leg", "Robot", "designs", "load_robot", "parse_robot"]
