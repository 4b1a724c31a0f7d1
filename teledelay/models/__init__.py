"""Physical blocks of the loop: the two arms, the operator's hand and the environment."""

from .arm import TwoLinkArm, inverse_kinematics
from .environment import Environment, make_environment
from .operator import Operator, make_operator

__all__ = ["TwoLinkArm", "inverse_kinematics", "Environment", "make_environment",
           "Operator", "make_operator"]
