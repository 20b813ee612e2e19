"""Who may do what: two roles with separate tokens.

* operator: commands (every POST, the teleop websocket, the UI's controls);
* viewer: watches everything (GET routes, the state stream, the 3D view), commands nothing. Through
  the viser proxy a viewer's browser may only move its own camera: its GUI and gizmo frames are
  dropped, so it cannot move the robot even by crafting websocket frames.
"""

from __future__ import annotations

import hmac
import secrets
from enum import StrEnum


class Role(StrEnum):
    OPERATOR = "operator"
    VIEWER = "viewer"


#: viser client -> server message types a viewer may send (everything else is dropped).
VIEWER_ALLOWED_VISER_MESSAGES = frozenset({"ViewerCameraMessage"})


class Tokens:
    def __init__(self, operator: str, viewer: str | None = None) -> None:
        if not operator:
            raise ValueError("the operator token must not be empty")
        self.operator = operator
        self.viewer = viewer or secrets.token_urlsafe(24)
        if hmac.compare_digest(self.operator.encode(), self.viewer.encode()):
            raise ValueError("the viewer token must differ from the operator token")

    def role(self, given: str | None) -> Role | None:
        if not given:
            return None
        g = given.encode()
        if hmac.compare_digest(g, self.operator.encode()):
            return Role.OPERATOR
        if hmac.compare_digest(g, self.viewer.encode()):
            return Role.VIEWER
        return None


def bearer(header: str) -> str:
    return header[7:].strip() if header.lower().startswith("bearer ") else ""


def viewer_may_send(frame: bytes | str) -> bool:
    """True if a viewer's viser frame is harmless (a camera move); False for anything else."""
    if isinstance(frame, str):
        return False
    try:
        import msgspec

        msg = msgspec.msgpack.decode(frame)
    except Exception:  # noqa: BLE001 - undecodable: drop it
        return False
    return isinstance(msg, dict) and msg.get("type") in VIEWER_ALLOWED_VISER_MESSAGES


def is_gui_click(frame: bytes | str, uuid: str) -> bool:
    """True if a viser frame is a GUI update of the element ``uuid`` (e.g. the take-over button)."""
    if not uuid or isinstance(frame, str):
        return False
    try:
        import msgspec

        msg = msgspec.msgpack.decode(frame)
    except Exception:  # noqa: BLE001
        return False
    return isinstance(msg, dict) and msg.get("type") == "GuiUpdateMessage" and msg.get("uuid") == uuid
