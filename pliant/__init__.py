"""pliant: ground control and teleoperation for a micro overactuated aerial manipulator with an
origami delta arm.

Everything pliant installs lives under this one package: ``pliant.control`` (the pure math),
``pliant.hardware`` (drivers and the simulator), ``pliant.server`` (the onboard server) and
``pliant.web`` (the operator UI). The names below are the small public API for scripts::

    from pliant import Client, load_params, inverse_kinematics

    with Client("http://127.0.0.1:8000", token) as c:     # missions and telemetry
        c.arm(); c.takeoff(1.0)

    p = load_params("myrobot.toml")                        # parameters, validated
    ik = inverse_kinematics([0.0, 0.0, 0.14], p.delta)     # IkResult(ok, theta, reason)
    res = run_experiment("hover-pitch", seed=3)            # one of the paper's experiments

They are imported on first use, so ``import pliant`` stays light (the flight core never loads the
HTTP client, and the client never loads matplotlib).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from pliant import accel as _accel

_accel.install()  # the compiled core, when built and current (pliant/accel.py); else the sources

__version__ = "0.2.0"

#: public name -> (module, attribute)
_EXPORTS: dict[str, tuple[str, str]] = {
    # the client for missions and telemetry
    "Client": ("pliant.web.client", "Client"),
    "AsyncClient": ("pliant.web.client", "AsyncClient"),
    "PliantAPIError": ("pliant.web.client", "PliantAPIError"),
    "Unauthorized": ("pliant.web.client", "Unauthorized"),
    "NotFound": ("pliant.web.client", "NotFound"),
    "Conflict": ("pliant.web.client", "Conflict"),
    "InvalidRequest": ("pliant.web.client", "InvalidRequest"),
    "RateLimited": ("pliant.web.client", "RateLimited"),
    "Unavailable": ("pliant.web.client", "Unavailable"),
    "ConnectionLost": ("pliant.web.client", "ConnectionLost"),
    "Restarted": ("pliant.web.client", "Restarted"),
    "Teleop": ("pliant.web.client", "Teleop"),
    "AsyncTeleop": ("pliant.web.client", "AsyncTeleop"),
    # the typed state and answers (every field's unit, frame and meaning in its description)
    "Snapshot": ("pliant.server.messages", "Snapshot"),
    "Refusal": ("pliant.server.messages", "Refusal"),
    "CommandOutcome": ("pliant.web.models", "CommandOutcome"),
    "Health": ("pliant.web.models", "Health"),
    "MissionStatus": ("pliant.web.models", "MissionStatus"),
    "MissionLogRow": ("pliant.web.models", "MissionLogRow"),
    # the telemetry topics (Client.stream): the snapshot cut by concern
    "Topic": ("pliant.server.topics", "Topic"),
    "PoseTopic": ("pliant.server.topics", "PoseTopic"),
    "ArmTopic": ("pliant.server.topics", "ArmTopic"),
    "ContactTopic": ("pliant.server.topics", "ContactTopic"),
    "SafetyTopic": ("pliant.server.topics", "SafetyTopic"),
    "MissionTopic": ("pliant.server.topics", "MissionTopic"),
    "BatteryTopic": ("pliant.server.topics", "BatteryTopic"),
    # the mission documents the console offers (a copy to start from: name -> document)
    "MISSION_PRESETS": ("pliant.web.missions", "PRESETS"),
    # parameters
    "Params": ("pliant.control.params", "Params"),
    "load_params": ("pliant.control.params", "load_params"),
    "default_params": ("pliant.control.params", "default_params"),
    "ParamsError": ("pliant.control.errors", "ParamsError"),
    # kinematics of the origami delta arm and the body-arm coupling
    "DeltaGeometry": ("pliant.control.delta", "DeltaGeometry"),
    "IkResult": ("pliant.control.delta", "IkResult"),
    "FkResult": ("pliant.control.delta", "FkResult"),
    "inverse_kinematics": ("pliant.control.delta", "inverse_kinematics"),
    "forward_kinematics": ("pliant.control.delta", "forward_kinematics"),
    "is_reachable": ("pliant.control.delta", "is_reachable"),
    "home_position": ("pliant.control.delta", "home_position"),
    # the paper's experiments
    "EXPERIMENTS": ("pliant.server.experiments", "EXPERIMENTS"),
    "experiment_options": ("pliant.server.experiments", "experiment_options"),
    "run_experiment": ("pliant.server.experiments", "run"),
}

__all__ = [
    "__version__",
    "Client",
    "AsyncClient",
    "PliantAPIError",
    "Unauthorized",
    "NotFound",
    "Conflict",
    "InvalidRequest",
    "RateLimited",
    "Unavailable",
    "ConnectionLost",
    "Restarted",
    "Teleop",
    "AsyncTeleop",
    "Snapshot",
    "Refusal",
    "CommandOutcome",
    "Health",
    "MissionStatus",
    "MissionLogRow",
    "Topic",
    "PoseTopic",
    "ArmTopic",
    "ContactTopic",
    "SafetyTopic",
    "MissionTopic",
    "BatteryTopic",
    "MISSION_PRESETS",
    "Params",
    "load_params",
    "default_params",
    "ParamsError",
    "DeltaGeometry",
    "IkResult",
    "FkResult",
    "inverse_kinematics",
    "forward_kinematics",
    "is_reachable",
    "home_position",
    "EXPERIMENTS",
    "experiment_options",
    "run_experiment",
]

if TYPE_CHECKING:  # for type checkers and IDEs; at run time the names load lazily
    from pliant.control.delta import (
        DeltaGeometry,
        FkResult,
        IkResult,
        forward_kinematics,
        home_position,
        inverse_kinematics,
        is_reachable,
    )
    from pliant.control.errors import ParamsError
    from pliant.control.params import Params, default_params, load_params
    from pliant.server.experiments import EXPERIMENTS, experiment_options
    from pliant.server.experiments import run as run_experiment
    from pliant.server.messages import Refusal, Snapshot
    from pliant.server.topics import (
        ArmTopic,
        BatteryTopic,
        ContactTopic,
        MissionTopic,
        PoseTopic,
        SafetyTopic,
        Topic,
    )
    from pliant.web.client import (
        AsyncClient,
        AsyncTeleop,
        Client,
        Conflict,
        ConnectionLost,
        InvalidRequest,
        NotFound,
        PliantAPIError,
        RateLimited,
        Restarted,
        Teleop,
        Unauthorized,
        Unavailable,
    )
    from pliant.web.missions import PRESETS as MISSION_PRESETS
    from pliant.web.models import CommandOutcome, Health, MissionLogRow, MissionStatus


def __getattr__(name: str) -> Any:
    try:
        module, attr = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module 'pliant' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), attr)
    globals()[name] = value  # once loaded, a plain attribute
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
