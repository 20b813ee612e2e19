"""The built-in simulator (default backend)."""

from pliant.hardware.sim.backends import SimArm, SimFlight
from pliant.hardware.sim.plant import Plant, build_plant, nominal_plant, sample_plant
from pliant.hardware.sim.simulator import SimConfig, SimTruth, Simulator, Surface

__all__ = [
    "Plant",
    "SimArm",
    "SimConfig",
    "SimFlight",
    "SimTruth",
    "Simulator",
    "Surface",
    "build_plant",
    "nominal_plant",
    "sample_plant",
]
