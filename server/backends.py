"""Which backends the server drives: the simulator, the real drivers, or a mix (bench tests).

``--fc`` selects the MAVLink driver for the flight side and ``--arm`` the Dynamixel driver for the arm;
a side without a URI runs on the simulator. Devices are opened here, before the server starts, so a
missing port or servo is a one-line error, not a traceback.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from pliant.control.params import Params
from pliant.hardware.backend import ArmBackend, FlightBackend
from pliant.hardware.sim import AnySimulator, SimArm, SimConfig, SimFlight, Surface
from pliant.hardware.sim import build_simulator as _build
from pliant.server.messages import DevicesView
from pliant.server.settings import Settings


@dataclass
class Backends:
    flight: FlightBackend
    arm: ArmBackend
    sim: AnySimulator | None  # advanced by the loop when any side runs on it
    sim_flies: bool  # the simulator is the flight side (its truth describes the flight)
    description: str

    def devices(self) -> DevicesView:
        """Driver status for the UI and /api/state."""
        ev = getattr(self.flight, "events", None)
        errs = getattr(self.arm, "errors", None)
        return DevicesView(
            flight=type(self.flight).__name__,
            arm=type(self.arm).__name__,
            flight_mode=self.flight.command_mode if ev is not None else "",
            flight_events=tuple(list(ev)[-5:]) if ev is not None else (),
            flight_counters={k: int(v) for k, v in getattr(self.flight, "counters", {}).items()},
            arm_errors=tuple(list(errs)[-5:]) if errs is not None else (),
        )

    def close(self) -> None:
        for b in (self.flight, self.arm):
            try:
                b.close()
            except Exception:
                pass


def build_simulator(params: Params, s: Settings) -> AnySimulator:
    """The simulator of the settings' world on the plant ``s.physics`` names."""
    surface = None
    if s.sim_surface_x_m is not None:
        surface = Surface((s.sim_surface_x_m, 0.0, -1.0), (-1.0, 0.0, 0.0))
    cfg = SimConfig(
        seed=s.sim_seed, gust_m_s=s.sim_gust_m_s, surface=surface, start_hovering=not s.sim_start_landed
    )
    return _build(s.physics, params, cfg)


def build_backends(params: Params, s: Settings) -> Backends:
    """Open the configured backends. Raises BackendError, ServoFault or InvalidInputError with the
    reason (a device that does not open, a servo that does not answer, a bad URI)."""
    sim = build_simulator(params, s) if not (s.fc and s.arm) else None
    flight: FlightBackend
    arm: ArmBackend
    if s.fc:
        from pliant.hardware.mavlink import MavlinkFlight, load_signing_key

        key = load_signing_key(s.fc_signing_key) if s.fc_signing_key else None
        tlog = None
        if s.fc_tlog and s.record_dir:
            tlog = Path(s.record_dir) / f"pliant-{time.strftime('%Y%m%d-%H%M%S')}.tlog"
        flight = MavlinkFlight(
            s.fc,
            params,
            mode=s.fc_mode,
            signing_key=key,
            tlog=tlog,
            heartbeat_timeout_s=s.fc_heartbeat_timeout_s,
            state_rate_hz=s.fc_state_rate_hz,
            setpoint_custom_mode=s.fc_setpoint_mode,
            odometry=s.fc_odometry,
        )
    else:
        assert sim is not None
        flight = SimFlight(sim)
    try:
        if s.arm:
            from pliant.hardware.dynamixel import DynamixelArm

            arm = DynamixelArm(s.arm, params)
        else:
            assert sim is not None
            arm = SimArm(sim)
    except Exception:
        flight.close()
        raise
    sim_name = f"simulator ({s.physics} physics)"
    desc = f"flight: {s.fc or sim_name} ({s.fc_mode if s.fc else 'actuator'}), arm: {s.arm or sim_name}"
    return Backends(flight, arm, sim, not s.fc, desc)
