"""Python client of the pliant API, for scripts: :class:`Client` (sync) and :class:`AsyncClient`.

    from pliant.web.client import Client
    with Client("http://127.0.0.1:8000", token) as c:
        c.arm(); c.takeoff(1.0); c.wait_for(lambda s: s["phase"] == "flying")
        c.set_stiffness(200)
        m = c.start_mission({"steps": [...]}); c.wait_mission(m["id"])

Errors from the server raise :class:`PliantAPIError` with its status and message.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from typing import Any

import httpx


class PliantAPIError(Exception):
    def __init__(self, status: int, message: str) -> None:
        super().__init__(f"{status}: {message}")
        self.status = status
        self.message = message


def _check(r: httpx.Response) -> Any:
    if r.status_code >= 400:
        try:
            msg = r.json().get("detail", r.text)
        except ValueError:
            msg = r.text
        raise PliantAPIError(r.status_code, str(msg))
    return r.json()


_ROUTES: dict[str, tuple[str, str, Callable[..., dict[str, Any] | None]]] = {
    "state": ("GET", "/api/state", lambda: None),
    "params": ("GET", "/api/params", lambda: None),
    "set_arm_target": ("POST", "/api/arm/target", lambda p_DE_m: {"p_DE_m": list(p_DE_m)}),
    "set_arm_height": ("POST", "/api/arm/height", lambda height_mm: {"height_mm": height_mm}),
    "set_stiffness": ("POST", "/api/arm/stiffness", lambda k_N_per_m: {"k_N_per_m": k_N_per_m}),
    "set_compensation": ("POST", "/api/arm/compensation", lambda enabled: {"enabled": bool(enabled)}),
    "set_ee_target": (
        "POST",
        "/api/ee/target",
        lambda p_WE_m, mode="auto": {"p_WE_m": list(p_WE_m), "mode": mode},
    ),
    "set_body_target": ("POST", "/api/body/target", lambda p_WB_m: {"p_WB_m": list(p_WB_m)}),
    "set_attitude": (
        "POST",
        "/api/body/attitude",
        lambda pitch_deg=None, yaw_deg=None: {"pitch_deg": pitch_deg, "yaw_deg": yaw_deg},
    ),
    "arm": ("POST", "/api/vehicle/arm", lambda: None),
    "disarm": ("POST", "/api/vehicle/disarm", lambda: None),
    "takeoff": ("POST", "/api/vehicle/takeoff", lambda altitude_m=1.0: {"altitude_m": altitude_m}),
    "land": ("POST", "/api/vehicle/land", lambda: None),
    "kill": ("POST", "/api/vehicle/kill", lambda: {"confirm": True}),
    "start_mission": ("POST", "/api/missions", lambda spec: spec),
    "missions": ("GET", "/api/missions", lambda: None),
}


class Client:
    """Synchronous client."""

    def __init__(
        self, base_url: str, token: str, timeout_s: float = 5.0, http: httpx.Client | None = None
    ) -> None:
        """``http``: an existing httpx client to use instead (e.g. FastAPI's TestClient)."""
        self._http = http or httpx.Client(base_url=base_url, timeout=timeout_s)
        self._http.headers["Authorization"] = f"Bearer {token}"

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    def _call(self, name: str, *args: Any, **kw: Any) -> Any:
        method, path, body = _ROUTES[name]
        payload = body(*args, **kw)
        return _check(self._http.request(method, path, json=payload))

    def __getattr__(self, name: str) -> Any:
        if name in _ROUTES:
            return lambda *a, **k: self._call(name, *a, **k)
        raise AttributeError(name)

    def mission(self, mid: str) -> dict[str, Any]:
        return _check(self._http.get(f"/api/missions/{mid}"))

    def abort_mission(self, mid: str) -> dict[str, Any]:
        return _check(self._http.post(f"/api/missions/{mid}/abort"))

    def wait_for(
        self, pred: Callable[[dict[str, Any]], bool], timeout_s: float = 30.0, poll_s: float = 0.05
    ) -> dict[str, Any]:
        """Poll the state until ``pred(state)``; raises TimeoutError with the last state's phase."""
        t0 = time.monotonic()
        while True:
            s = self.state()
            if pred(s):
                return s
            if time.monotonic() - t0 > timeout_s:
                raise TimeoutError(f"condition not met in {timeout_s} s (phase {s['phase']})")
            time.sleep(poll_s)

    def wait_mission(self, mid: str, timeout_s: float = 120.0) -> dict[str, Any]:
        t0 = time.monotonic()
        while True:
            m = self.mission(mid)
            if m["state"] not in ("pending", "running"):
                return m
            if time.monotonic() - t0 > timeout_s:
                raise TimeoutError(f"mission {mid} still {m['state']} after {timeout_s} s")
            time.sleep(0.1)


class AsyncClient:
    """Asynchronous client (same methods, awaitable)."""

    def __init__(self, base_url: str, token: str, timeout_s: float = 5.0) -> None:
        self._http = httpx.AsyncClient(
            base_url=base_url, headers={"Authorization": f"Bearer {token}"}, timeout=timeout_s
        )

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        await self._http.aclose()

    async def _call(self, name: str, *args: Any, **kw: Any) -> Any:
        method, path, body = _ROUTES[name]
        return _check(await self._http.request(method, path, json=body(*args, **kw)))

    def __getattr__(self, name: str) -> Any:
        if name in _ROUTES:
            return lambda *a, **k: self._call(name, *a, **k)
        raise AttributeError(name)

    async def mission(self, mid: str) -> dict[str, Any]:
        return _check(await self._http.get(f"/api/missions/{mid}"))

    async def abort_mission(self, mid: str) -> dict[str, Any]:
        return _check(await self._http.post(f"/api/missions/{mid}/abort"))

    async def wait_for(
        self, pred: Callable[[dict[str, Any]], bool], timeout_s: float = 30.0
    ) -> dict[str, Any]:
        t0 = time.monotonic()
        while True:
            s = await self.state()
            if pred(s):
                return s
            if time.monotonic() - t0 > timeout_s:
                raise TimeoutError(f"condition not met in {timeout_s} s (phase {s['phase']})")
            await asyncio.sleep(0.05)

    async def wait_mission(self, mid: str, timeout_s: float = 120.0) -> dict[str, Any]:
        t0 = time.monotonic()
        while True:
            m = await self.mission(mid)
            if m["state"] not in ("pending", "running"):
                return m
            if time.monotonic() - t0 > timeout_s:
                raise TimeoutError(f"mission {mid} still {m['state']} after {timeout_s} s")
            await asyncio.sleep(0.1)
