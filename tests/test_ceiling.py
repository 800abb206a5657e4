"""The ceiling reference (argmin_Θ V) and the optimizer's configuration."""

from __future__ import annotations

import copy

import pytest
import yaml
from typer.testing import CliRunner

from spc_cli.cli import app
from spc_cli.config import load_config
from spc_cli.errors import ConfigError
from tests.support.common import SMOKE


def smoke_raw() -> dict:
    return yaml.safe_load(SMOKE.read_text())


# -- bad optimizer settings: one line naming the field, exit 2, nothing written ---------------------


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda r: r["refine"]["optimizer"].update(rule="newton"), "refine.optimizer.rule"),
        (lambda r: r["refine"]["optimizer"].update(tol=0.0), "refine.optimizer.tol"),
        (lambda r: r["refine"]["optimizer"].update(beta=1.0), "refine.optimizer.beta"),
        (lambda r: r["refine"]["optimizer"].update(sigma=0.5), "refine.optimizer.sigma"),
        (lambda r: r["refine"]["optimizer"].update(max_iterations=0), "refine.optimizer.max_iterations"),
        (lambda r: r["refine"]["optimizer"].update(rule="adam", learning_rate=-0.1), "refine.optimizer.learning_rate"),
        (lambda r: r["refine"]["optimizer"].update(rule="fixed"), "refine.optimizer.step_size"),
        (
            lambda r: r["refine"].update(optimizer_by_method={"f-spc": {"beta": 2}}),
            "refine.optimizer_by_method.f-spc.beta",
        ),
        (lambda r: r["refine"].update(optimizer_by_method={"nope": {}}), "refine.optimizer_by_method.nope"),
        (lambda r: r["evaluate"].update(methods=["tpc", "tpc@lipschitz"]), "evaluate.methods.1"),
        (lambda r: r["evaluate"].update(methods=["tpc", "oracle@lipschitz"]), "evaluate.methods.1"),
        (lambda r: r["evaluate"].update(methods=["tpc", "iter-ls@lipschitz"]), "evaluate.methods.1"),
    ],
    ids=[
        "unknown-rule",
        "tol-zero",
        "beta-one",
        "sigma-half",
        "no-iterations",
        "negative-lr",
        "fixed-without-step",
        "override-beta",
        "override-unknown-method",
        "tpc-lipschitz",
        "oracle-lipschitz",
        "iter-ls-lipschitz",
    ],
)
def test_bad_optimizer_settings_are_refused(tmp_path, edit, field):
    raw = copy.deepcopy(smoke_raw())
    edit(raw)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(raw))
    with pytest.raises(ConfigError, match=rf"bad\.yaml: {field}\b"):
        load_config(path)
    res = CliRunner().invoke(app, ["collect", "--config", str(path), "--workdir", str(tmp_path / "w")])
    assert res.exit_code == 2 and res.stderr.count("\n") == 1 and "Traceback" not in res.stderr
    assert not (tmp_path / "w").exists()
