"""Config validation (spc_cli/config.py): every error names the file, the field and what was expected, in
load_config and through the CLI (exit 2, one line, nothing written)."""

from __future__ import annotations

import copy
import typing

import pytest
import yaml
from typer.testing import CliRunner

from spc_cli.cli import app
from spc_cli.config import load_config, parse_config
from spc_cli.errors import ConfigError
from spc_cli.methods import METHODS
from spc_cli.systems.linear import LINEAR
from tests.support.common import PLUGINS, SMOKE, smoke_raw


def expect_error(raw, pattern):
    with pytest.raises(ConfigError, match=pattern) as info:
        parse_config(raw, "cfg.yaml")
    assert str(info.value).startswith("cfg.yaml: ")
    assert "\n" not in str(info.value)


def test_smoke_config_loads():
    cfg = load_config(SMOKE)
    Q, R, P = cfg.weights(*LINEAR.true_matrices(cfg.system))
    assert Q.shape == (2, 2) and R.shape == (1, 1) and P.shape == (2, 2)
    assert cfg.n_train == 8


def test_unknown_key(raw):
    raw["refine"]["stepsize"] = 0.1
    expect_error(raw, r"refine\.stepsize: unknown key")


def test_wrong_matrix_shape(raw):
    raw["system"]["B"] = [[0.0], [0.1], [0.2]]
    expect_error(raw, r"system\.B: .*expected a 2 x any matrix")
    raw2 = copy.deepcopy(raw)
    raw2["system"]["B"] = [[0.0], [0.1]]
    raw2["system"]["A"] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
    expect_error(raw2, r"system\.A")


def test_non_positive_definite_R(raw):
    raw["cost"]["R"] = -0.1
    expect_error(raw, r"cost\.R: .*positive definite")


def test_indefinite_Q(raw):
    raw["cost"]["Q"] = [1.0, -1.0]
    expect_error(raw, r"cost\.Q: .*positive semidefinite")


def test_non_finite_number(raw):
    raw["system"]["disturbance"]["std"] = float("nan")
    expect_error(raw, r"system\.disturbance\.std")


def test_box_lower_above_upper(raw):
    raw["refine"]["box"] = {"lower": [0.0] * 6, "upper": [0.0] * 5 + [-1.0]}
    expect_error(raw, r"refine\.box\.lower")


def test_wrong_type_and_unknown_method(raw):
    raw["data"]["horizon"] = "long"
    expect_error(raw, r"data\.horizon: got \"long\"")
    raw["data"]["horizon"] = 12
    raw["evaluate"]["methods"] = ["tpc", "magic"]
    expect_error(raw, r"evaluate\.methods\.1")


def test_invalid_yaml_gives_line_and_column(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("experiment: x\nsystem:\n  A: [[1, 2]\n  B: 3\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml: invalid YAML at line \d+, column \d+"):
        load_config(bad)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.yaml")


def test_exact_active_set_needs_the_fast_path(raw):
    raw["evaluate"].setdefault("closed_loop", {}).update(exact_active_set=True, fast_path=False)
    expect_error(raw, r"evaluate\.closed_loop\.exact_active_set: got true; expected false, or fast_path: true")
    raw["evaluate"]["closed_loop"]["fast_path"] = True
    assert parse_config(raw, "cfg.yaml").evaluate.closed_loop.exact_active_set


def test_a_lipschitz_ablation_list_reads_only_the_listed_methods(raw):
    raw["refine"]["lipschitz_ablation"] = ["f-spc"]
    raw["evaluate"]["methods"] = [m for m in raw["evaluate"]["methods"] if "@" not in m]
    cfg = parse_config(copy.deepcopy(raw), "cfg.yaml")
    readings = [m for m in cfg.refine.all_methods if m.endswith("@lipschitz")]
    assert readings == ["f-spc@lipschitz"]
    assert [m for m in cfg.evaluated_methods if m.endswith("@lipschitz")] == ["f-spc@lipschitz"]
    raw["evaluate"]["methods"] = [*raw["evaluate"]["methods"], "plan-only@lipschitz"]
    expect_error(raw, r"evaluate\.methods.*plan-only@lipschitz.*lipschitz_ablation to list plan-only")


def test_lipschitz_readings_run_only_where_a_config_asks_and_every_committed_experiment_asks(raw):
    from tests.support.common import ROOT

    del raw["refine"]["lipschitz_ablation"]
    raw["evaluate"]["methods"] = [m for m in raw["evaluate"]["methods"] if "@lipschitz" not in m]
    cfg = parse_config(copy.deepcopy(raw), "cfg.yaml")
    assert cfg.refine.lipschitz_ablation is False
    assert not [m for m in cfg.refine.all_methods if m.endswith("@lipschitz")]
    for path in sorted((ROOT / "configs").glob("*.yaml")):  # the committed experiments ask for the ablation
        committed = load_config(path)
        assert committed.refine.lipschitz_ablation, path.name
        assert any(m.endswith("@lipschitz") for m in committed.refine.all_methods), path.name


def test_a_lipschitz_reading_changes_only_the_step_rule_and_keeps_the_optimizers_coordinates(raw):
    """Issue 28 item 5: the reading is the paper's rule for Algorithm 1's K steps with no window test, in the
    coordinates the optimized run steps in (box-scaled by default, or θ's units where the config says so)."""
    for scaling in ("box", "none"):
        raw["refine"]["optimizer"] = {**raw["refine"].get("optimizer", {}), "scaling": scaling}
        cfg = parse_config(copy.deepcopy(raw), "cfg.yaml")
        optimized, reading = cfg.refine.optimizer_for("f-spc"), cfg.refine.optimizer_for("f-spc@lipschitz")
        changed = {k for k, v in reading.model_dump().items() if optimized.model_dump()[k] != v}
        assert reading.scaling == scaling and reading.rule == "lipschitz" and reading.window == 0
        assert reading.max_iterations == cfg.refine.lipschitz_iterations
        assert changed <= {"rule", "window", "max_iterations"}, changed


def test_the_epsilon_sweep_names_its_points_and_candidates_have_no_step_rule_reading(raw):
    raw["refine"]["methods"] = [*raw["refine"]["methods"], "pc-diffctrl"]
    raw["refine"]["pc_diffctrl"] = {"epsilon": 0.1, "sweep": [0.01, 1.0]}
    cfg = parse_config(copy.deepcopy(raw), "cfg.yaml")
    assert "pc-diffctrl@0.01" in cfg.refine.all_methods and "pc-diffctrl@1" in cfg.refine.all_methods
    assert "pc-diffctrl@lipschitz" not in cfg.refine.all_methods
    assert cfg.nominal_condition_only("pc-diffctrl+preview") and not cfg.nominal_condition_only("tpc+preview")


@pytest.mark.parametrize("method", [m for m, info in METHODS.items() if info.learns_weights])
def test_every_method_that_learns_weights_refuses_a_zero_weight_at_validation(tmp_path, method):
    """Asked of the method, not its name: PC-DiffCtrl and DiffCtrl on rollouts learn log diag(Q) as DiffCtrl does,
    so `cost.Q=[1,0]` is one line naming cost.Q before anything runs (it failed in refine with a RuntimeWarning)."""
    from typer.testing import CliRunner

    from spc_cli.cli import app

    args = ["run", "--config", str(SMOKE), "--data-root", str(tmp_path / "d"), "--set", "cost.Q=[1,0]"]
    args += ["--set", f"refine.methods=[{method}]", "--set", "refine.lipschitz_ablation=false"]
    args += ["--set", f"evaluate.methods=[tpc,{method}]"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2 and result.stderr.count("\n") == 1, result.stderr
    assert "cost.Q" in result.stderr and f"{method} learns log diag(Q)" in result.stderr
    assert not (tmp_path / "d").exists()


# ---- Bad optimizer and ceiling settings are refused.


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


# ---- Bad optimizer settings through the CLI: one line naming the field, nothing written.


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


# ---- The default controllers follow what the system provides.


def test_default_controllers_follow_what_the_system_provides(tmp_path):
    # the README's plugin walkthrough: no evaluate section, theta_true = None (no oracle), a prior (nominal)
    from spc_cli.config import load_config

    raw = yaml.safe_load((PLUGINS / "msd.yaml").read_text())
    del raw["evaluate"]["methods"]
    path = tmp_path / "walk.yaml"
    path.write_text(yaml.safe_dump(raw))
    cfg = load_config(path)
    assert cfg.evaluate.methods == ["tpc", *raw["refine"]["methods"], "nominal"]
    linear = load_config(SMOKE)  # lists its own; without a list a linear system gets the oracle
    raw = yaml.safe_load(SMOKE.read_text())
    del raw["evaluate"]["methods"]
    (tmp_path / "lin.yaml").write_text(yaml.safe_dump(raw))
    assert load_config(tmp_path / "lin.yaml").evaluate.methods[-1] == "oracle" and linear.evaluate.methods


# ---- The config reference (docs/config.md) is the schema's, and `spc config show` prints the effective config.


def test_docs_config_md_is_the_reference_the_schema_renders_with_every_key_documented():
    from spc_cli.config_reference import COMMAND, UndocumentedError, render, tables, type_text
    from spc_cli.schema import Strict
    from tests.support.common import ROOT

    text = render()  # refuses a field without a docstring
    assert (ROOT / "docs" / "config.md").read_text() == text, f"docs/config.md is stale: regenerate it by `{COMMAND}`"
    for key in ("`n_trajectories`", "`lipschitz_ablation`", "`exact_active_set`", "`mass_kg`", "`target`", "`lambda`"):
        assert key in text, key  # the shared sections, each system kind's and each method's refine section
    assert "| `horizon` | int (≥ 1) | required |" in text
    assert type_text(typing.Literal["tpc", "nominal"]) == "`tpc` | `nominal`"

    class Undocumented(Strict):
        """A section whose field has no docstring."""

        x: int = 1

    with pytest.raises(UndocumentedError, match=r"demo\.x"):
        tables([("demo", Undocumented)])


def test_config_show_prints_the_effective_config_which_reads_back_the_same_and_a_broken_one_is_one_line(tmp_path):
    shown = runner.invoke(app, ["config", "show", "--config", str(SMOKE), "--set", "refine.tau=3"])
    assert shown.exit_code == 0, shown.stderr
    back = parse_config(yaml.safe_load(shown.stdout), "shown.yaml")
    assert back.model_dump() == load_config(SMOKE, ["refine.tau=3"]).model_dump()
    assert "n_deploy:" in shown.stdout  # a default the file does not write, filled in
    bad = runner.invoke(app, ["config", "show", "--config", str(SMOKE), "--set", "data.horizon=-1"])
    stage_error = runner.invoke(app, ["collect", "--config", str(SMOKE), "--set", "data.horizon=-1",
                                      "--workdir", str(tmp_path / "run")])  # fmt: skip
    assert bad.exit_code == 2 and bad.stdout == "" and bad.stderr.count("\n") == 1
    assert bad.stderr == stage_error.stderr and not (tmp_path / "run").exists()
    assert "docs/config.md" in " ".join(runner.invoke(app, ["--help"]).stdout.split())
