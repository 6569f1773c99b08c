"""Pure, headless control core for tendon-driven continuum manipulators.

The model and controller of Du et al., "Tendon friction compensation and slack avoidance for
trajectory tracking control of the tendon-driven medical continuum manipulator" (AFSMC), under
the signs, frames and units of CONVENTIONS.md. No I/O beyond reading parameter files, no threads,
no globals; deterministic for a given seed.
"""

from .allocation import Allocation, allocate, generalized_force
from .config import ConfigError
from .controllers import (CONTROLLER_KINDS, ControlOutput, Controller, Observation, RMRC,
                          SlidingModeController)
from .corrections import make_controller
from .dynamics import forward_dynamics, kinetic_energy, model_terms, potential_energy
from .gains import ControllerParams, load_controller
from .inverse_kinematics import (WorkspaceError, differential_ik, inverse_kinematics,
                                 workspace_radius)
from .kinematics import backbone, configuration, jacobian, jacobian_dot, tip_position, tip_position_3d
from .reference import JointReference, OuterLoop
from .robot import DahlCapstan, Limits, Robot, load_robot
from .trajectories import Reference, Trajectory, check_workspace
from .trajectory_files import load_trajectory
from .jog import Jog

__all__ = [
    "Allocation", "allocate", "generalized_force", "ConfigError", "CONTROLLER_KINDS",
    "ControlOutput", "Controller", "Observation", "RMRC", "SlidingModeController",
    "make_controller", "forward_dynamics", "kinetic_energy", "model_terms", "potential_energy",
    "ControllerParams", "load_controller", "WorkspaceError", "differential_ik",
    "inverse_kinematics", "workspace_radius", "backbone", "configuration", "jacobian",
    "jacobian_dot", "tip_position", "tip_position_3d", "JointReference", "OuterLoop",
    "DahlCapstan", "Limits", "Robot", "load_robot", "Reference", "Trajectory",
    "check_workspace", "load_trajectory", "Jog",
]
