"""The README does what it says: its plugin walkthrough and its Python example run as written, outside the repo."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from tests.support.common import ROOT, SMOKE

README = (ROOT / "README.md").read_text()
SPC = Path(sys.executable).with_name("spc")


def section(title: str) -> str:
    start = README.index(f"## {title}")
    end = README.find("\n## ", start + 1)
    return README[start : end if end > 0 else None]


def blocks(text: str) -> list[tuple[str, str, str]]:
    """(language, code, the text before it) of every fenced block of ``text``."""
    found, position = [], 0
    for match in re.finditer(r"```(\w+)\n(.*?)```", text, re.S):
        found.append((match.group(1), textwrap.dedent(match.group(2)), text[position : match.start()]))
        position = match.end()
    return found


def run_shell_line(line: str, cwd: Path) -> subprocess.CompletedProcess:
    """One README command; ``spc`` is the installed script of this environment (the README's venv)."""
    words = line.split()
    assert words[0] == "spc", line
    return subprocess.run([str(SPC), *words[1:]], cwd=cwd, capture_output=True, text=True, timeout=600)


def test_the_plugin_walkthrough_runs_as_written_outside_the_repo(tmp_path):
    assert ROOT not in tmp_path.parents
    written = []
    for language, code, before in blocks(section("Bring your own system")):
        if language in ("python", "yaml"):
            # the file the step names: the last `folder/file.ext` in backticks before the block
            name = re.findall(r"`([\w./-]+\.(?:py|yaml))`", before)[-1]
            (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
            (tmp_path / name).write_text(code)
            written.append(name)
        elif language == "sh":
            assert written == ["my-system/plant.py", "my-system/my-system.yaml"]
            for line in code.strip().splitlines():
                result = run_shell_line(line.split("#")[0].strip(), tmp_path)
                assert result.returncode == 0, (line, result.stderr)
                assert "Traceback" not in result.stderr
    report = (tmp_path / "data" / "my-system" / "report" / "results.md").read_text()
    assert "nominal (physics prior)" in report and "F-SPC" in report
    assert "seed-1: seed 1" in result.stdout  # `spc show` of the experiment folder: both seeds, one heading each
    # editing the plugin makes the next run recompute instead of reusing the old trajectories
    plant = tmp_path / "my-system" / "plant.py"
    plant.write_text(plant.read_text().replace("0.01 * noise", "0.02 * noise"))
    again = run_shell_line("spc collect --config my-system/my-system.yaml --seed 0", tmp_path)
    assert again.returncode == 0 and "up to date" not in again.stderr


def test_the_python_example_runs_as_written(tmp_path):
    (tmp_path / "configs").mkdir()
    shutil.copy(SMOKE, tmp_path / "configs" / "smoke.yaml")
    [(language, code, _)] = blocks(section("From Python"))
    assert language == "python"
    result = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    assert "data/smoke/report/results.md" in result.stdout
    assert "deployment_cost" in result.stdout and "gradient_mapping_norm" in result.stdout
    assert (tmp_path / "data" / "smoke" / "seed-1" / "evaluate" / "tpc" / "metrics.json").is_file()


def test_a_smoke_run_in_a_clean_clone_leaves_git_status_empty(tmp_path):
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout")
    clone = tmp_path / "clone"
    subprocess.run(["git", "clone", "--quiet", str(ROOT), str(clone)], check=True, timeout=120)
    result = subprocess.run(
        [str(SPC), "run", "--config", "configs/smoke.yaml", "--seeds", "0", "-q"], cwd=clone, capture_output=True
    )
    assert result.returncode == 0, result.stderr
    assert (clone / "data" / "smoke" / "report" / "results.md").is_file()
    status = subprocess.run(["git", "status", "--porcelain"], cwd=clone, capture_output=True, text=True, check=True)
    assert status.stdout == ""
