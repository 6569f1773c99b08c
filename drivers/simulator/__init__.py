"""The simulated rig: plant physics, actuators, sensors, loads and switchable effects."""

from .config import PlantSpec, load_plant
from .plant import PlantDivergedError, Simulator, Truth

__all__ = ["PlantSpec", "load_plant", "PlantDivergedError", "Simulator", "Truth"]
