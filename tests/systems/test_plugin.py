"""The plugin kind (spc_cli/systems/plugin.py): a user's own system through the CLI, a bad or non-affine
plugin named, an edited plugin making its artifacts stale, plugin outputs of the wrong shape, NaN, an
exception or infinite bounds refused, and a plugin's model fields reaching its task."""

from __future__ import annotations

import json
import shutil
import textwrap

import numpy as np
import pandas as pd
import pytest
import yaml
from typer.testing import CliRunner

from spc_cli.cli import app
from spc_cli.config import parse_config
from spc_cli.errors import ConfigError, DataError
from spc_cli.mpc import watching_divergence
from spc_cli.systems import build_task
from spc_cli.systems.linear import AR1Disturbance, LinearPlant
from spc_cli.systems.plugin import PluginPlant
from tests.support.common import PLUGINS
from tests.support.plugins.cubic import CubicSpringOscillator

# ---- A user's own system through the plugin protocol, and bad plugins named.


PLUGIN = PLUGINS / "msd.yaml"
runner = CliRunner()


def test_plugin_system_runs_through_the_whole_cli(tmp_path):
    result = runner.invoke(
        app,
        [
            "run",
            "--config",
            str(PLUGIN),
            "--data-root",
            str(tmp_path / "d"),
            "--out",
            str(tmp_path / "rep"),
            "--no-figures",
            "-q",
        ],
    )
    assert result.exit_code == 0, result.stderr
    run = tmp_path / "d" / "msd-plugin" / "seed-0"
    theta = np.load(run / "identify" / "model.npz")
    assert list(theta["names"]) == ["stiffness_per_mass", "damping_per_mass", "inverse_mass"]
    for method in ("tpc", "f-spc", "u-spc", "diffctrl", "tpc+dob"):
        metrics = json.loads((run / "evaluate" / method / "metrics.json").read_text())
        assert np.isfinite(metrics["deployment_cost"]) and np.isfinite(metrics["rmse"])
        U = pd.read_parquet(run / "evaluate" / method / "rollout.parquet")["u0"].dropna()
        assert U.abs().max() <= 5.0 + 1e-9  # the plugin's input bounds
    assert "V (deployment cost)" in (tmp_path / "rep" / "details.md").read_text()
    assert "| controller | V, median [IQR] |" in (tmp_path / "rep" / "results.md").read_text()


@pytest.mark.parametrize(
    "target, message",
    [
        ("tests.support.plugins.nope:X", "cannot import module 'tests.support.plugins.nope'"),
        ("tests.support.plugins.msd:Missing", "has no 'Missing'"),
        ("tests.support.plugins.msd:MassSpringDamper", "system.params"),
    ],
)
def test_bad_plugin_is_named(target, message):
    raw = yaml.safe_load(PLUGIN.read_text())
    raw["system"]["target"] = target
    if message == "system.params":
        raw["system"]["params"] = {"no_such_parameter": 1}
    with pytest.raises(ConfigError, match=message):
        parse_config(raw, "p.yaml")


def test_non_affine_plugin_is_refused(monkeypatch):
    from tests.support.plugins import msd

    original = msd.MassSpringDamper.matrices

    def curved(self, theta):
        A, B = original(self, theta)
        return A + 0.1 * theta[0] ** 2, B

    monkeypatch.setattr(msd.MassSpringDamper, "matrices", curved)
    raw = yaml.safe_load(PLUGIN.read_text())
    raw["system"]["params"] = {"friction_n": 0.31}  # a fresh instance, not the cached one
    with pytest.raises(ConfigError, match="not affine in θ"):
        parse_config(raw, "p.yaml")


# ---- Nothing is wrong silently: an edited plugin, a plugin output of the wrong shape or NaN, a plugin that raises,
# infinite input bounds.


@pytest.fixture(autouse=True)
def fresh_plugin_modules(monkeypatch):
    """Each test imports its own myplug package, as a new `spc` process would."""
    import sys

    from spc_cli.systems import plugin as plugin_module

    for name in [m for m in sys.modules if m == "myplug" or m.startswith("myplug.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setattr(plugin_module, "_PLUGINS", {})
    yield
    for name in [m for m in sys.modules if m == "myplug" or m.startswith("myplug.")]:
        del sys.modules[name]


def plugin_project(tmp_path, step_body: str):
    """A package of its own (tmp/proj/myplug) holding a copy of the example plugin with another step()."""
    project = tmp_path / "proj"
    (project / "myplug").mkdir(parents=True)
    (project / "myplug" / "__init__.py").write_text("")
    source = (PLUGINS / "msd.py").read_text()
    head, _, _ = source.partition("    def step(self, x, u, t, noise):")
    (project / "myplug" / "msd.py").write_text(
        head + "    def step(self, x, u, t, noise):\n" + textwrap.indent(step_body, " " * 8)
    )
    raw = yaml.safe_load((PLUGINS / "msd.yaml").read_text())
    raw["system"]["target"] = "myplug.msd:MassSpringDamper"
    (project / "plug.yaml").write_text(yaml.safe_dump(raw))
    return project


GOOD_STEP = """pos, vel = x[:, 0], x[:, 1]
force = u[:, 0] - self.k * pos - self.c * vel
return np.stack([pos + self.dt * vel, vel + self.dt * force / self.m + self.noise_std * noise[:, 1]], axis=1)
"""


def test_editing_a_plugin_makes_its_artifacts_stale(tmp_path, monkeypatch):
    project = plugin_project(tmp_path, GOOD_STEP)
    monkeypatch.chdir(project)
    args = ["--config", "plug.yaml", "--workdir", "run"]
    assert runner.invoke(app, ["collect", *args, "-q"]).exit_code == 0
    first = (project / "run" / "collect" / "trajectories.parquet").read_bytes()
    up_to_date = runner.invoke(app, ["collect", *args])
    assert up_to_date.exit_code == 0 and "up to date" in up_to_date.stderr
    # edit step(): a stiffer spring. The same process would keep the old module, so drop it the way a new
    # `spc` process starts without it
    monkeypatch.delitem(__import__("sys").modules, "myplug.msd")
    from spc_cli.systems import plugin as plugin_module

    monkeypatch.setattr(plugin_module, "_PLUGINS", {})
    body = GOOD_STEP.replace("self.k * pos", "3.0 * self.k * pos")
    (project / "myplug" / "msd.py").write_text(
        (project / "myplug" / "msd.py").read_text().replace(GOOD_STEP.splitlines()[1], body.splitlines()[1])
    )
    rerun = runner.invoke(app, ["collect", *args])
    assert rerun.exit_code == 0 and "up to date" not in rerun.stderr, rerun.stderr
    assert (project / "run" / "collect" / "trajectories.parquet").read_bytes() != first


def test_a_comment_added_to_a_plugin_is_reported_as_its_source_changing(tmp_path, monkeypatch):
    """The outputs of a plugin's run depend on its source: after an edit (a comment), the next stage names the
    source as what changed and collect as the stage to rerun, and `spc show` marks every stage that read it."""
    project = plugin_project(tmp_path, GOOD_STEP)
    monkeypatch.chdir(project)
    args = ["--config", "plug.yaml", "--workdir", "run", "-q"]
    for stage in ("collect", "identify"):
        assert runner.invoke(app, [stage, *args]).exit_code == 0
    shown = runner.invoke(app, ["show", "run"])
    assert shown.exit_code == 0 and "STALE" not in shown.stdout, shown.stdout
    source = project / "myplug" / "msd.py"
    source.write_text(source.read_text() + "# a comment\n")
    stale = runner.invoke(app, ["build-scenarios", *args])
    assert stale.exit_code == 2 and stale.stderr.count("\n") == 1, stale.stderr
    assert "(system.target's source changed); the earliest stage they change is collect" in stale.stderr
    shown = runner.invoke(app, ["show", "run"])
    marked = [line for line in shown.stdout.splitlines() if "STALE" in line]
    assert len(marked) == 2 and all("system.target's source changed: rerun this stage" in line for line in marked)


def test_a_plugin_step_of_the_wrong_shape_is_refused(tmp_path, monkeypatch):
    # returns (N, 1) for a 2-state system: broadcasting would make x1 = x0 silently
    project = plugin_project(tmp_path, "return x[:, :1] + self.dt\n")
    monkeypatch.chdir(project)
    res = runner.invoke(app, ["collect", "--config", "plug.yaml", "--workdir", "run", "-q"])
    assert res.exit_code == 2, res.stderr
    assert "myplug.msd:MassSpringDamper.step returned shape (10, 1); expected (10, 2)" in res.stderr
    assert res.stderr.count("\n") == 1 and res.stderr.startswith("spc: error: ")
    assert not (project / "run").exists()


def test_a_plugin_step_that_returns_nan_is_refused(tmp_path, monkeypatch):
    project = plugin_project(tmp_path, "return x * np.nan\n")
    monkeypatch.chdir(project)
    res = runner.invoke(app, ["collect", "--config", "plug.yaml", "--workdir", "run"])
    assert res.exit_code == 2 and "returned NaN or Inf" in res.stderr
    assert not (project / "run").exists()


def test_the_example_plugin_still_runs(tmp_path):
    shutil.copy(PLUGINS / "msd.yaml", tmp_path / "msd.yaml")
    res = runner.invoke(
        app, ["collect", "--config", str(tmp_path / "msd.yaml"), "--workdir", str(tmp_path / "r"), "-q"]
    )
    assert res.exit_code == 0, res.stderr


def test_a_plugin_that_raises_is_one_line_naming_it(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "boom.py").write_text((PLUGINS / "msd.py").read_text().replace("class MassSpringDamper", "class Boom"))
    raw = yaml.safe_load((PLUGINS / "msd.yaml").read_text())
    raw["system"]["target"] = "boom:Boom"
    (tmp_path / "boom.yaml").write_text(yaml.safe_dump(raw))
    from spc_cli.systems import plugin as plugin_module

    monkeypatch.setattr(plugin_module, "_PLUGINS", {})
    # in step(): the plant breaks down at step 3 (a DataError naming the method and the step)
    raw["system"]["params"]["fail_at_step"] = 3
    (tmp_path / "fails.yaml").write_text(yaml.safe_dump(raw))
    res = runner.invoke(app, ["collect", "--config", "fails.yaml", "--data-root", str(tmp_path / "d")])
    assert res.exit_code == 2 and res.stderr.count("\n") == 1, res.stderr
    assert "boom:Boom.step raised RuntimeError: plant broke down at step 3" in res.stderr
    assert not (tmp_path / "d").exists()
    # at import: the module itself raises
    monkeypatch.setattr(plugin_module, "_PLUGINS", {})
    monkeypatch.delitem(__import__("sys").modules, "boom", raising=False)
    (tmp_path / "boom.py").write_text('raise RuntimeError("boom at import")\n')
    res = runner.invoke(app, ["collect", "--config", "boom.yaml", "--data-root", str(tmp_path / "d")])
    assert res.exit_code == 2 and res.stderr.count("\n") == 1, res.stderr
    assert "importing module 'boom' raised RuntimeError: boom at import" in res.stderr
    monkeypatch.delitem(__import__("sys").modules, "boom", raising=False)


def test_infinite_plugin_input_bounds_are_refused_before_any_qp(tmp_path, monkeypatch):
    # Clarabel cannot take an infinite bound (it ends in NumericalError mid-evaluation): refuse it at load
    project = plugin_project(tmp_path, "return x\n")
    source = (project / "myplug" / "msd.py").read_text()
    bounds = "(np.array([-force_max_n]), np.array([force_max_n]))"
    assert bounds in source
    (project / "myplug" / "msd.py").write_text(source.replace(bounds, "(np.array([-np.inf]), np.array([force_max_n]))"))
    monkeypatch.chdir(project)
    res = runner.invoke(app, ["collect", "--config", "plug.yaml", "--workdir", "run"])
    assert res.exit_code == 2 and res.stderr.count("\n") == 1, res.stderr
    assert "finite input_bounds" in res.stderr and not (project / "run").exists()


# ---- A plugin's NaN from a bounded state is still a plugin error inside the divergence watch.


def test_a_plugin_nan_from_a_bounded_state_is_still_a_plugin_error_inside_the_watch():
    plant = PluginPlant(CubicSpringOscillator(nan_below=0.5))
    x0 = np.array([[0.1, 0.0], [3.0, 0.0]])
    with watching_divergence(1e6), pytest.raises(DataError, match="within the divergence bound.*a plugin error"):
        plant.simulate(x0, lambda t, X: np.zeros((2, 1)), np.zeros((2, 5, 2)))


def test_a_plugins_model_fields_reach_its_regulation_task(raw):
    from spc_cli.lq import QuadraticCost
    from spc_cli.systems.linear import regulation_task

    cfg = parse_config(raw, "s.yaml")
    plant = LinearPlant(np.eye(2), np.ones((2, 1)), AR1Disturbance(np.zeros(2), 0.1, 0.0), x0_std=1.0)
    model = build_task(cfg).model
    prior = np.arange(6.0)
    task = regulation_task(cfg, plant, QuadraticCost(np.eye(2), np.eye(1), np.eye(2)), model=model, prior=prior)
    assert task.model is model and task.theta_nominal is prior


def test_a_plugins_input_bounds_clip_what_its_plant_receives_in_collect_and_on_policy_flights(tmp_path):
    """The actuator saturates: with an excitation far beyond ±5 N, the recorded (applied) inputs of collect and of
    iter-LS's own flights lie within the plugin's bounds and reach them; a plan applied for V is not clipped."""
    sets = ["data.policy.excitation_std=40", "refine.methods=[iter-ls]", "evaluate.methods=[tpc]"]
    args = ["--config", str(PLUGIN), "--seed", "0", "--workdir", str(tmp_path / "run"), "-q"]
    args += [a for item in sets for a in ("--set", item)]
    for stage in ("collect", "identify", "build-scenarios", "refine"):
        res = runner.invoke(app, [stage, *args])
        assert res.exit_code == 0, res.stderr
    flights = [tmp_path / "run" / "collect" / "trajectories.parquet"]
    flights += sorted((tmp_path / "run" / "refine" / "iter-ls" / "flights").rglob("trajectories.parquet"))
    assert len(flights) > 1
    for path in flights:
        u = pd.read_parquet(path)["u0"].dropna().to_numpy()
        assert np.abs(u).max() == 5.0, path  # saturated, never beyond
    plant = build_task(parse_config(yaml.safe_load(PLUGIN.read_text()), str(PLUGIN))).plant
    x0, W = np.zeros((1, 2)), np.zeros((1, 3, 2))
    assert not np.array_equal(
        plant.apply_inputs(x0, np.full((1, 3, 1), 50.0), W), plant.apply_inputs(x0, np.full((1, 3, 1), 5.0), W)
    )
