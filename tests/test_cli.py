"""The ``tas-sb3`` entry point."""

import subprocess
import sys

from tas_sb3.cli import main


def test_help_lists_commands(capsys):
    try:
        main(["--help"])
    except SystemExit as exc:
        assert exc.code == 0
    out = capsys.readouterr().out
    assert "tas-sb3" in out and "COMMAND" in out


def test_console_script_runs():
    proc = subprocess.run([sys.executable, "-m", "tas_sb3.cli", "--help"], capture_output=True,
                          text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    assert "usage: tas-sb3" in proc.stdout
