"""The command line answers --help and turns user errors into one line, exit status 2."""

import subprocess
import sys

from tools.cli import main


def test_help_lists_commands(capsys):
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "Usage" in out


def test_unknown_command_is_a_usage_error(capsys):
    assert main(["no-such-command"]) == 2
    assert "no-such-command" in capsys.readouterr().err


def test_console_script_runs():
    proc = subprocess.run(
        [sys.executable, "-m", "tools", "--help"], capture_output=True, text=True, check=False
    )
    assert proc.returncode == 0, proc.stderr
