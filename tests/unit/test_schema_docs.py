"""Every field of every schema the server publishes has a description: its unit, frame and meaning
(the snapshot, the commands' outcomes, missions, health, the parameters, the requests, the errors,
the teleop socket's frames), one definition read by the Python client and the OpenAPI document."""

from __future__ import annotations

from typing import Annotated, Any

import msgspec
import pytest

from pliant.server.settings import Settings
from pliant.web.app import create_app, openapi_with_snapshot


def undescribed(schemas: dict[str, Any]) -> list[str]:
    """``Schema.field`` of every property without a description."""
    out = []
    for name, sch in schemas.items():
        for field, prop in (sch.get("properties") or {}).items():
            if not str(prop.get("description") or "").strip():
                out.append(f"{name}.{field}")
    return out


@pytest.fixture(scope="module")
def document() -> dict[str, Any]:
    s = Settings(port=0, token="t" * 24, ui=False, record_dir="", state_dir="")
    return openapi_with_snapshot(create_app(s, "t" * 24))


def test_schema_every_field_of_every_schema_has_a_description(document):
    schemas = document["components"]["schemas"]
    for name in ("Snapshot", "SafetyView", "ControlView", "MissionView", "CommandOutcome", "Applied",
                 "Health", "MissionStatus", "MissionLogRow", "Params", "ErrorOut", "Refusal", "TeleopIn",
                 "MissionSpec", "PushStep", "PoseTopic", "ArmTopic", "ContactTopic", "SafetyTopic",
                 "MissionTopic", "BatteryTopic"):  # fmt: skip
        assert name in schemas, name
    assert len(schemas["Snapshot"]["properties"]) >= 50
    assert undescribed(schemas) == []


def test_schema_enumerations_are_published(document):
    s = document["components"]["schemas"]
    assert set(s["Snapshot"]["properties"]["phase"]["enum"]) == {
        "idle",
        "takeoff",
        "flying",
        "landing",
        "killed",
    }
    assert "fold_retract" in s["SafetyView"]["properties"]["state"]["enum"]
    assert set(s["FoldingView"]["properties"]["level"]["enum"]) == {"ok", "caution", "critical"}
    assert "interrupted" in s["MissionStatus"]["properties"]["state"]["enum"]


def test_schema_the_check_finds_a_field_without_one():
    class Bare(msgspec.Struct):
        a_m: Annotated[float, msgspec.Meta(description="described, m")]
        b: int

    _, comps = msgspec.json.schema_components([Bare])
    assert undescribed(comps) == ["Bare.b"]


def test_schema_routes_answer_their_published_types(document):
    paths = document["paths"]

    def ref(path: str, method: str, status: str = "200") -> str:
        return paths[path][method]["responses"][status]["content"]["application/json"]["schema"].get(
            "$ref", ""
        )

    assert ref("/api/health", "get").endswith("/Health")
    assert ref("/api/state", "get").endswith("/Snapshot")
    assert ref("/api/arm/stiffness", "post").endswith("/CommandOutcome")
    assert ref("/api/arm/stiffness", "post", "409").endswith("/ErrorOut")
    assert ref("/api/missions/{mid}", "get").endswith("/MissionStatus")
    assert ref("/api/params", "get").endswith("/Params")
