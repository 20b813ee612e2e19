"""`pliant replay`: a record plays into the viser view, with a timeline to seek."""

import time

import httpx
import pytest
import viser
from websockets.sync.client import connect

from pliant.server.settings import Settings
from pliant.web.embedded import EmbeddedServer
from tests.integration.test_viser_ui import CAMERA, decode
from tests.polling import wait_for

TOKEN = "replay-token"


@pytest.fixture(scope="module")
def record(tmp_path_factory):
    d = tmp_path_factory.mktemp("rec")
    with EmbeddedServer(Settings(port=0, ui=False, record_dir=str(d)), TOKEN) as srv:
        h = {"Authorization": f"Bearer {TOKEN}"}
        httpx.post(f"{srv.url}/api/vehicle/arm", headers=h)
        httpx.post(f"{srv.url}/api/vehicle/takeoff", headers=h, json={"altitude_m": 1.0})

        def state() -> dict:
            return httpx.get(f"{srv.url}/api/state", headers=h).json()

        # a take-off and 3 s of the robot's time in flight (at 50 Hz: 150 snapshots) in the record
        assert wait_for(lambda: state()["phase"] == "flying", 60, 0.05), "no take-off"
        t_fly = state()["t_s"]
        assert wait_for(lambda: state()["t_s"] > t_fly + 3.0, 60, 0.05), "no flight"
    (path,) = d.glob("pliant-*.mcap")
    return path


def test_replay_plays_the_record_and_seeks(record):
    import msgspec

    from pliant.web.replay import ReplayUI

    ui = ReplayUI(record)
    try:
        assert ui.t1 - ui.t0 > 2.0 and len(ui.states) > 100
        with connect(
            f"ws://127.0.0.1:{ui.port}",
            subprotocols=[f"viser-v{viser.__version__}"],
            max_size=None,
            # No keepalive: its 20 s pong deadline closed this socket (1011) in a loaded run, before
            # the seek was seen; this test waits on its own conditions.
            ping_interval=None,
        ) as ws:
            msgs: list = []
            want = {"Time (s)", "Speed", "Pause", "Stiffness (N/m)"}
            t_end = time.monotonic() + 30
            labels: set = set()
            while not want <= labels and time.monotonic() < t_end:  # the timeline's controls arrive
                msgs += decode(ws.recv(timeout=30))
                labels = {(m.get("props") or {}).get("label") for m in msgs}
            assert want <= labels, labels
            ws.send(msgspec.msgpack.encode(CAMERA))
            uuid = next(m["uuid"] for m in msgs if (m.get("props") or {}).get("label") == "Time (s)")
            ui.playing = False
            ws.send(
                msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": 1.0}})
            )
            assert wait_for(lambda: abs(ui.t_play - (ui.t0 + 1.0)) <= 1e-6, 30, 0.05), ui.t_play
            # the body drawn is the recorded one at that time
            want_p = ui.state_at(ui.t_play)["p_WB"]
            assert wait_for(
                lambda: tuple(ui.scene.body.position) == pytest.approx(want_p, abs=1e-6), 30, 0.05
            ), (
                tuple(ui.scene.body.position),
                want_p,
            )
        with pytest.raises(Exception, match="replay"):
            ui.commands.takeoff(1.0)
    finally:
        ui.stop()


def test_replay_cli_rejects_a_missing_file(tmp_path):
    from pliant.cli import main

    assert main(["replay", str(tmp_path / "nope.mcap")]) == 2


def test_export_and_replay_reject_a_file_that_is_not_a_record(tmp_path, capsys):
    from pliant.cli import main

    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"garbage")
    assert main(["export", str(bad), "--out", str(tmp_path / "out")]) == 2
    assert "not an MCAP file" in capsys.readouterr().err
    assert main(["replay", str(bad), "--seconds", "0.1"]) == 2
    assert "not an MCAP file" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
