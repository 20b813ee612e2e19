import subprocess
import sys

from pliant.cli import main
from pliant.control.params import default_params_text


def test_cli_help_works(capsys):
    assert main([]) == 0
    assert "params" in capsys.readouterr().out
    out = subprocess.run([sys.executable, "-m", "pliant", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "serve" in out.stdout


def test_cli_params_show_prints_paper_numbers(capsys):
    assert main(["params", "show"]) == 0
    out = capsys.readouterr().out
    assert "thrust/weight 2.43" in out and "778 rad/s" in out


def test_cli_params_check_reports_the_bad_key(tmp_path, capsys):
    f = tmp_path / "p.toml"
    f.write_text(default_params_text().replace("value = 0.070, source", "value = -0.07, source"))
    assert main(["params", "check", str(f)]) == 2
    assert "delta.l_p" in capsys.readouterr().err


def test_cli_serve_takes_the_state_dir_as_every_setting(tmp_path):
    """``pliant serve --state-dir DIR`` (the missions kept across restarts), like PLIANT_STATE_DIR."""
    from pliant.cli import build_parser
    from pliant.server.settings import Settings

    args = build_parser().parse_args(["serve", "--state-dir", str(tmp_path), "--record-dir", ""])
    over = {k: v for k, v in vars(args).items() if k in Settings.model_fields and v is not None}
    assert Settings(**over).state_dir == str(tmp_path) and over["record_dir"] == ""
