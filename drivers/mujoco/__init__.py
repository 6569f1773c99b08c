"""The arm in MuJoCo (the optional ``mujoco`` extra): a discretised backbone, spatial tendons
through spacer-disk sites, MuJoCo's own tendon friction loss and joint damping."""

from .config import MujocoSpec, is_mujoco_plant, load_mujoco_plant
from .model import ArmModel, build_model

__all__ = ["MujocoSpec", "is_mujoco_plant", "load_mujoco_plant", "ArmModel", "build_model",
           "MujocoDriver"]


def __getattr__(name: str):  # the driver imports mujoco: only when it is asked for
    if name == "MujocoDriver":
        from .driver import MujocoDriver
        return MujocoDriver
    raise AttributeError(name)
