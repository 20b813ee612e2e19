"""The built-in simulator (default backend)."""

from hardware.sim.backends import SimArm, SimFlight
from hardware.sim.simulator import SimConfig, SimTruth, Simulator, Surface

__all__ = ["SimArm", "SimConfig", "SimFlight", "SimTruth", "Simulator", "Surface"]
