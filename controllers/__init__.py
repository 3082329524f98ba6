"""The paper's controllers and the R4 kinematics they use.

Each law is one short file; :data:`CONTROLLERS` maps the command-line names to classes.
Nothing here imports the host or fmpy.
"""

from r4cosim.controllers.base import Controller, GainError
from r4cosim.controllers.pid import CartesianPID
from r4cosim.controllers.feedforward import DualSpaceFeedforward
from r4cosim.controllers.adaptive import DualSpaceAdaptive
from r4cosim.controllers.joint_pid import JointPID
from r4cosim.controllers.open_loop import ZeroTorque
from r4cosim.controllers.reference import (CartesianPIDNumpy, CartesianPIDPython,
                                           DualSpaceFeedforwardNumpy, DualSpaceAdaptiveNumpy)

CONTROLLERS = {
    "pid": CartesianPID,
    "ff": DualSpaceFeedforward,
    "adaptive": DualSpaceAdaptive,
    "joint-pid": JointPID,
    "zero": ZeroTorque,
    "pid-numpy": CartesianPIDNumpy,
    "pid-python": CartesianPIDPython,
    "ff-numpy": DualSpaceFeedforwardNumpy,
    "adaptive-numpy": DualSpaceAdaptiveNumpy,
}

__all__ = ["Controller", "GainError", "CONTROLLERS", "make_controller"]


def make_controller(name, **gains):
    """Controller by command-line name with gains by the paper's names."""
    cls = CONTROLLERS.get(name)
    if cls is None:
        raise GainError(f"unknown controller '{name}': choose one of {', '.join(CONTROLLERS)}")
    return cls(**gains)
