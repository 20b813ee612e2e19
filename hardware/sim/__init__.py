"""The simulator (default backend), on the built-in plant or the MuJoCo model of the robot."""

from pliant.hardware.sim.backends import PHYSICS, AnySimulator, SimArm, SimFlight, build_simulator
from pliant.hardware.sim.plant import Plant, build_plant, nominal_plant, sample_plant
from pliant.hardware.sim.simulator import SimConfig, SimTruth, Simulator, Surface

__all__ = [
    "PHYSICS",
    "AnySimulator",
    "Plant",
    "SimArm",
    "SimConfig",
    "SimFlight",
    "SimTruth",
    "Simulator",
    "Surface",
    "build_plant",
    "build_simulator",
    "nominal_plant",
    "sample_plant",
]
