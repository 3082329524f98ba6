"""The paper's controllers and the R4 kinematics they use.

Each law is one short file; :data:`CONTROLLERS` maps the command-line names to classes.
Nothing here imports the host or fmpy, and importing this package imports nothing else: a
controller's module (with numba and its compiled step) is imported when its name is first
looked up, so that ``r4 --help`` and a command-line error cost no compilation or cache loading.
"""

import importlib
from collections.abc import Mapping

__all__ = ["Controller", "GainError", "CONTROLLERS", "make_controller"]

_M = "r4cosim.controllers."


class _Registry(Mapping):
    """name -> controller class, each class imported on first lookup (names listed without it)."""

    def __init__(self, where):
        self._where = dict(where)

    def __getitem__(self, name):
        module, cls = self._where[name]
        return getattr(importlib.import_module(_M + module), cls)

    def __iter__(self):
        return iter(self._where)

    def __len__(self):
        return len(self._where)

    def __contains__(self, name):
        return name in self._where


CONTROLLERS = _Registry({
    "pid": ("pid", "CartesianPID"),
    "ff": ("feedforward", "DualSpaceFeedforward"),
    "adaptive": ("adaptive", "DualSpaceAdaptive"),
    "joint-pid": ("joint_pid", "JointPID"),
    "zero": ("open_loop", "ZeroTorque"),
    "pid-numpy": ("reference", "CartesianPIDNumpy"),
    "pid-python": ("reference", "CartesianPIDPython"),
    "ff-numpy": ("reference", "DualSpaceFeedforwardNumpy"),
    "adaptive-numpy": ("reference", "DualSpaceAdaptiveNumpy"),
})


def __getattr__(name):
    if name in ("Controller", "GainError"):
        return getattr(importlib.import_module(_M + "base"), name)
    raise AttributeError(f"module 'r4cosim.controllers' has no attribute '{name}'")


def unknown_controller(name):
    """The message for a name that is not in CONTROLLERS (None when it is)."""
    if isinstance(name, str) and name in CONTROLLERS:
        return None
    return f"unknown controller '{name}': choose one of {', '.join(CONTROLLERS)}"


def make_controller(name, **gains):
    """Controller by command-line name with gains by the paper's names."""
    why = unknown_controller(name)
    if why:
        from r4cosim.controllers.base import GainError
        raise GainError(why)
    return CONTROLLERS[name](**gains)
