import subprocess
import sys

from exoctrl.cli import main


def test_help_lists_commands(capsys):
    try:
        main(["--help"])
    except SystemExit as exc:
        assert exc.code == 0
    out = capsys.readouterr().out
    assert "bench" in out


def test_no_command_exits_2():
    assert main([]) == 2


def test_console_entry_point_runs():
    proc = subprocess.run([sys.executable, "-m", "exoctrl.cli", "--version"], capture_output=True, text=True)
    assert proc.returncode == 0 and "exoctrl" in proc.stdout
