"""The SITL rig: one simulator behind the MAVLink autopilot and the emulated servo bus."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any

from pliant.control.params import Params
from pliant.hardware.sim import SimConfig, Surface, build_simulator
from pliant.hardware.sitl.autopilot import SitlAutopilot
from pliant.hardware.sitl.dxl_emulator import DxlBus, EmulatedServo, SimPlant


@dataclass
class SitlConfig:
    """``pliant sitl`` options. ``servo_baud_register`` / ``return_delay`` set the emulated servos'
    EEPROM (3 = 1 Mbps and 0 after ``pliant arm-setup``; factory servos are 1 = 57600 and 250).
    ``physics``: the plant behind the protocols (``builtin`` or ``mujoco``, the MuJoCo model of the
    robot's own description)."""

    seed: int = 0
    gust_m_s: float = 0.0
    surface_x_m: float | None = 1.2
    mavlink_bind: tuple[str, int] = ("127.0.0.1", 14550)
    mavlink_outs: tuple[tuple[str, int], ...] = ()
    signing_key: bytes | None = None
    ids: tuple[int, int, int] = (1, 2, 3)
    servo_baud_register: int = 3
    return_delay: int = 0
    wire_timing: bool = True
    autopilot: dict[str, Any] = field(default_factory=dict)
    physics: str = "builtin"


class SitlRig:
    def __init__(self, params: Params, config: SitlConfig | None = None) -> None:
        c = config or SitlConfig()
        self.config = c
        self.params = params
        surface = Surface((c.surface_x_m, 0.0, -1.0), (-1.0, 0.0, 0.0)) if c.surface_x_m is not None else None
        self.sim = build_simulator(
            c.physics,
            params,
            SimConfig(seed=c.seed, gust_m_s=c.gust_m_s, surface=surface, start_hovering=False),
        )
        self.lock = threading.Lock()
        self.autopilot = SitlAutopilot(
            self.sim,
            self.lock,
            params,
            bind=c.mavlink_bind,
            outs=c.mavlink_outs,
            signing_key=c.signing_key,
            **c.autopilot,
        )
        plant = SimPlant(self.sim, self.lock, params)
        servos = [
            EmulatedServo(i, k, plant, baud_register=c.servo_baud_register, return_delay=c.return_delay)
            for k, i in enumerate(c.ids)
        ]
        self.bus = DxlBus(servos, wire_timing=c.wire_timing)

    def start(self) -> SitlRig:
        self.bus.start()  # it shortens the thread switch interval: the autopilot thread lets go sooner
        self.autopilot.start()
        return self

    def stop(self) -> None:
        self.autopilot.stop()
        self.bus.stop()

    def __enter__(self) -> SitlRig:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def fc_uri(self) -> str:
        return self.autopilot.uri()

    @property
    def arm_uri(self) -> str:
        return self.bus.uri()
