"""The default rule, L-BFGS-B, and the one vocabulary of how a run ended (spc_cli.optim)."""

from __future__ import annotations

import pytest
import yaml
from typer.testing import CliRunner

from spc_cli.cli import app
from tests.support.common import SMOKE

runner = CliRunner()


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("refine.optimizer.rule", "newton", "refine.optimizer.rule"),
        ("refine.optimizer.tol", 0.0, "refine.optimizer.tol"),
        ("refine.optimizer.tol", -1e-6, "refine.optimizer.tol"),
        ("refine.optimizer.max_evaluations", 0, "refine.optimizer.max_evaluations"),
        ("refine.optimizer.unbounded_factor", 0.0, "refine.optimizer.unbounded_factor"),
        ("refine.optimizer.unbounded_factor", -5.0, "refine.optimizer.unbounded_factor"),
        ("refine.ceiling.random_starts", 0, "refine.ceiling"),
    ],
)
def test_bad_optimizer_settings_are_one_line_naming_the_field_and_write_nothing(tmp_path, field, value, message):
    raw = yaml.safe_load(SMOKE.read_text())
    if field.startswith("refine.ceiling"):
        raw["refine"]["ceiling"] = {"starts": [], "random_starts": value}
    else:
        raw["refine"]["optimizer"][field.rsplit(".", 1)[1]] = value
    config = tmp_path / "bad.yaml"
    config.write_text(yaml.safe_dump(raw))
    res = runner.invoke(app, ["collect", "--config", str(config), "--data-root", str(tmp_path / "d")])
    assert res.exit_code == 2 and res.stderr.count("\n") == 1, res.stderr
    assert message in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "d").exists()
