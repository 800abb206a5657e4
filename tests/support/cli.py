"""Running the CLI in-process the way the CLI and stage tests do (tests/cli/test_cli.py, tests/stages/test_artifacts.py)."""

from __future__ import annotations

import hashlib
from pathlib import Path

from typer.testing import CliRunner

from spc_cli.cli import app
from tests.support.common import SMOKE

runner = CliRunner()


def invoke(*args):
    return runner.invoke(app, [str(a) for a in args])


def tree_hashes(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def stage(name, workdir, config=SMOKE, *extra):
    return invoke(name, "--config", config, "--seed", 0, "--workdir", workdir, "--quiet", *extra)


def assert_user_error(result, pattern, code=2):
    assert result.exit_code == code, (result.exit_code, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("spc: error: "), result.stderr
    assert "Traceback" not in result.stderr
    assert pattern in lines[0], lines[0]
