"""The built-in simulator (default backend)."""

from pliant.hardware.sim.backends import SimArm, SimFlight
from pliant.hardware.sim.simulator import SimConfig, SimTruth, Simulator, Surface

__all__ = ["SimArm", "SimConfig", "SimFlight", "SimTruth", "Simulator", "Surface"]
