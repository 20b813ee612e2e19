"""The hardware commands as a user runs them: `pliant arm-setup` on factory servos, `pliant sitl`
with a scheduled fault, and the errors they give for bad input."""

from __future__ import annotations

import os
import subprocess
import sys

from pliant.cli import main
from pliant.hardware.sitl.dxl_emulator import DxlBus, IdealPlant


def test_arm_setup_then_read(capsys):
    with DxlBus.xl330s(IdealPlant(start_ticks=[1100, 1200, 1300]), baud_register=1, return_delay=250) as b:
        # Wide timing margins: the emulator is a thread of this process on a busy machine.
        uri = b.uri(latency_ms=50, fault_ms=3000)
        assert main(["arm-setup", uri]) == 0
        out = capsys.readouterr().out
        assert "servo 1: XL330-M288-T at 57600 baud" in out
        assert "servo 3: ok at 1000000 baud, return delay 0 us" in out
        assert all(b.servo(i).get("baud_rate") == 3 for i in (1, 2, 3))
        assert main(["arm-setup", uri, "--read"]) == 0
        out = capsys.readouterr().out
        assert "servo 2: 1200 ticks" in out and "deg" in out


def test_arm_setup_errors(capsys):
    assert main(["arm-setup", "dynamixel:///dev/x?baud=7"]) == 2
    assert "baud 7" in capsys.readouterr().err
    with DxlBus.xl330s(IdealPlant(), ids=(1, 2)) as b:
        # the emulator's margins (a thread of this process on a busy machine), servo 3 added
        uri = b.uri(latency_ms=50).replace("ids=1,2", "ids=1,2,3")
        assert main(["arm-setup", uri]) == 2
        assert "servo 3: missing" in capsys.readouterr().err


def test_sitl_prints_the_uris_and_injects_a_scheduled_fault():
    p = subprocess.run(
        [sys.executable, "-m", "pliant", "sitl", "--mavlink", "127.0.0.1:0", "--seconds", "1.5",
         "--fault", "overload:2@0.5"],
        capture_output=True, text=True, timeout=60, env=dict(os.environ),
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    lines = p.stdout.splitlines()
    assert lines[0].startswith("pliant sitl: flight controller  udpout://127.0.0.1:")
    assert "dynamixel:///dev/pts/" in lines[1] and "ids=1,2,3" in lines[1]
    assert "pliant serve --fc udpout://" in lines[2]
    assert any("injected overload on servo 2" in s for s in lines)
    assert lines[-1] == "pliant sitl: stopped"


def test_sitl_rejects_a_bad_fault_spec():
    p = subprocess.run(
        [sys.executable, "-m", "pliant", "sitl", "--mavlink", "127.0.0.1:0", "--seconds", "0.2",
         "--fault", "melted:2@1"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert p.returncode != 0 and "--fault 'melted:2@1'" in p.stderr


def test_serve_offers_every_hardware_option():
    from pliant.cli import build_parser

    ap = build_parser()
    args = ap.parse_args(
        ["serve", "--fc", "udpout://127.0.0.1:1", "--arm", "dynamixel:///dev/x", "--fc-mode", "setpoint",
         "--fc-setpoint-mode", "6", "--fc-signing-key", "k", "--fc-heartbeat-timeout", "2"]
    )  # fmt: skip
    assert (args.fc_setpoint_mode, args.fc_mode, args.fc_heartbeat_timeout_s) == (6, "setpoint", 2.0)


def test_serve_refuses_a_heartbeat_timeout_below_the_heartbeat_period(capsys):
    """The autopilot beats once a second: a shorter timeout would flap the link between beats."""
    assert (
        main(["serve", "--fc", "udpout://127.0.0.1:1", "--fc-heartbeat-timeout", "0.5", "--port", "0"]) == 2
    )
    err = capsys.readouterr().err
    assert "fc_heartbeat_timeout_s" in err and "1.2" in err
