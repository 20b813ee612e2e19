"""Who may do what, and how a request says who it is.

Two roles with separate tokens:

* operator: commands (every POST, the teleop websocket, the UI's controls);
* viewer: watches everything (GET routes, the state stream, the 3D view), commands nothing. Through
  the viser proxy a viewer's browser may only move its own camera: its GUI and gizmo frames are
  dropped, so it cannot move the robot even by crafting websocket frames.

A request presents a credential in one of three ways: ``Authorization: Bearer <token>`` (scripts), the
``pliant_auth`` cookie (browsers: set once by ``/?token=…``, then the token leaves the address bar;
HttpOnly, SameSite=Strict, Secure behind TLS), or ``?token=`` on the page and websocket URLs (tools).
The cookie holds a value derived from the token (HMAC), never the token itself.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import secrets
import urllib.parse
from enum import StrEnum

COOKIE = "pliant_auth"


class Role(StrEnum):
    OPERATOR = "operator"
    VIEWER = "viewer"


#: viser client -> server message types a viewer may send (everything else is dropped).
VIEWER_ALLOWED_VISER_MESSAGES = frozenset({"ViewerCameraMessage"})


def _derive(token: str) -> str:
    mac = hmac.new(token.encode(), b"pliant-browser-cookie-v1", hashlib.sha256).digest()
    return base64.urlsafe_b64encode(mac).rstrip(b"=").decode()


class Tokens:
    def __init__(self, operator: str, viewer: str | None = None) -> None:
        if not operator:
            raise ValueError("the operator token must not be empty")
        self.operator = operator
        self.viewer = viewer or secrets.token_urlsafe(24)
        if hmac.compare_digest(self.operator.encode(), self.viewer.encode()):
            raise ValueError("the viewer token must differ from the operator token")
        self._cookies = {Role.OPERATOR: _derive(self.operator), Role.VIEWER: _derive(self.viewer)}

    def role(self, given: str | None) -> Role | None:
        """The role of a token (None: no token, or a wrong one)."""
        if not given:
            return None
        g = given.encode()
        if hmac.compare_digest(g, self.operator.encode()):
            return Role.OPERATOR
        if hmac.compare_digest(g, self.viewer.encode()):
            return Role.VIEWER
        return None

    def cookie_for(self, role: Role) -> str:
        return self._cookies[role]

    def role_of_cookie(self, value: str | None) -> Role | None:
        if not value:
            return None
        v = value.encode()
        for role, c in self._cookies.items():
            if hmac.compare_digest(v, c.encode()):
                return role
        return None

    def credential_id(self, role: Role) -> str:
        """A stable, non-secret name for a credential (rate-limit buckets, logs)."""
        return f"{role.value}:{self._cookies[role][:8]}"


def bearer(header: str) -> str:
    return header[7:].strip() if header.lower().startswith("bearer ") else ""


def cookie_value(cookie_header: str, name: str = COOKIE) -> str | None:
    for part in cookie_header.split(";"):
        k, _, v = part.strip().partition("=")
        if k == name:
            return v
    return None


def query_token(query_string: bytes) -> str | None:
    q = urllib.parse.parse_qs(query_string.decode("latin-1"), keep_blank_values=False)
    vals = q.get("token")
    return vals[0] if vals else None


def identify(
    tokens: Tokens, headers: dict[str, str], query_string: bytes, allow_query: bool
) -> tuple[Role | None, str]:
    """(role, how) from a request's headers: bearer first, then the cookie, then ``?token=``."""
    b = bearer(headers.get("authorization", ""))
    if b:
        return tokens.role(b), "bearer"
    c = cookie_value(headers.get("cookie", ""))
    if c:
        return tokens.role_of_cookie(c), "cookie"
    if allow_query:
        q = query_token(query_string)
        if q:
            return tokens.role(q), "query"
    return None, ""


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
