import dataclasses
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from innon import cli


def test_generated_parser_lists_stage_commands():
    help_text = cli.build_parser().format_help()
    assert "space" in help_text and "demo" in help_text


def test_parse_builds_frozen_command():
    cmd = cli.parse(["space", "describe", "--json"])
    assert cmd.json is True
    with pytest.raises(dataclasses.FrozenInstanceError):
        cmd.json = False


def test_field_types(tmp_path):
    @cli.command("zz-test cmd")
    @dataclass(frozen=True)
    class Cmd:
        """Test command."""

        src: Path = cli.arg(help="source", positional=True)
        n: int = cli.arg(3, help="count")
        names: tuple[str, ...] = cli.arg((), help="names")
        flag: bool = cli.arg(False)

        def run(self):
            return 0

    try:
        c = cli.parse(["zz-test", "cmd", str(tmp_path), "--n", "5", "--names", "a", "b", "--flag"])
        assert c == Cmd(src=tmp_path, n=5, names=("a", "b"), flag=True)
        with pytest.raises(SystemExit):
            cli.parse(["zz-test", "cmd", str(tmp_path), "--n", "x"])
    finally:
        cli._COMMANDS.pop(("zz-test", "cmd"))


def test_console_script_runs():
    out = subprocess.run(
        [sys.executable, "-m", "innon.cli", "space", "describe"], capture_output=True, text=True, check=True
    )
    assert "right_gripper" in out.stdout
