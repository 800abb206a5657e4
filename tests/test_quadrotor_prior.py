"""The quadrotor's controller knows the prior, never the plant.

Every controller (the feedforward, the MPC with each disturbance treatment, its observer, the data
policy) is fed the same observed states at the same times by a replaying plant. Changing the plant's
true mass and lag must leave every input unchanged; changing the prior must change the feedforward.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, replace

import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from spc_cli.cli import app
from spc_cli.config import parse_config
from spc_cli.systems import build_task
from spc_cli.systems.quadrotor import QuadrotorPlant, nominal_theta
from tests.support.common import ROOT, SMOKE_QUAD

PRIOR = {"mass_kg": 0.9, "attitude_lag_s": 0.12}  # the plant's are 1.0 kg and 0.15 s (the defaults)
STEPS = 30


@dataclass(frozen=True)
class ReplayPlant(QuadrotorPlant):
    """A plant that reports recorded states whatever the inputs: every controller sees the same observations."""

    recorded: np.ndarray | None = None  # (N, steps + 1, 8)

    def simulate(self, x0, policy, steps, rng=None, noise=None):
        X = self.recorded[:, : steps + 1].copy()
        U = np.stack([policy(t, X[:, t]) for t in range(steps)], axis=1)
        return X, U


def raw_config(plant_edit: dict | None = None, prior: dict | None = PRIOR) -> dict:
    raw = yaml.safe_load(SMOKE_QUAD.read_text())
    raw["data"]["horizon"] = STEPS
    raw["system"].update(plant_edit or {})
    if prior is not None:
        raw["system"]["prior"] = dict(prior)
    return raw


def replayed_task(raw: dict, recorded: np.ndarray):
    task = build_task(parse_config(raw, "q.yaml"))
    p = task.plant
    return replace(task, plant=ReplayPlant(p.params, p.wind, p.measurement_noise_std, recorded=recorded))


def controller_inputs(task, flights: int = 3) -> dict[str, np.ndarray]:
    """Every input the task's controllers give for the replayed observations."""
    theta = task.theta_nominal * (1 + 0.01 * np.cos(np.arange(task.theta_nominal.size)))  # an identified-like θ
    w_bar = 0.01 * np.sin(np.arange(task.horizon * 8, dtype=float)).reshape(task.horizon, 8)
    cases = list(task.plant.recorded[:flights, 0])
    inputs = {"feedforward": task.u_ff, "reference": task.r, "theta_nominal": task.theta_nominal}
    for mode in ("none", "preview", "preview-full", "dob"):
        batch = task.closed_loop(theta, cases, mode=mode, w_bar=w_bar)
        inputs[f"mpc {mode}"] = np.stack([f.U for f in batch.flights])
    inputs["data policy"] = task.collect(np.random.default_rng(3), flights)[1]
    inputs["data policy gain"] = task.baseline_gain()
    return inputs


@pytest.fixture(scope="module")
def recorded() -> np.ndarray:
    task = build_task(parse_config(raw_config(), "q.yaml"))
    rng = np.random.default_rng(0)
    noise = rng.standard_normal((3, STEPS + 1, 8)) * np.array([0.1] * 3 + [0.1] * 3 + [0.02] * 2)
    return task.r[None, : STEPS + 1] + noise


def test_the_plants_true_mass_and_lag_change_no_controllers_input(recorded):
    base = controller_inputs(replayed_task(raw_config(), recorded))
    other = controller_inputs(replayed_task(raw_config({"mass_kg": 1.4, "attitude_lag_s": 0.3}), recorded))
    assert base.keys() == other.keys()
    for name in base:
        np.testing.assert_array_equal(base[name], other[name], err_msg=name)


def test_the_prior_changes_the_feedforward_and_the_nominal_model(recorded):
    base = controller_inputs(replayed_task(raw_config(), recorded))
    other = controller_inputs(replayed_task(raw_config(prior={"mass_kg": 1.1, "attitude_lag_s": 0.12}), recorded))
    lighter = np.abs(other["feedforward"][:, 2] / base["feedforward"][:, 2] - 1.1 / 0.9)
    assert lighter.max() < 1e-12  # the thrust feedforward scales with the prior's mass, exactly
    for name in ("theta_nominal", "mpc none", "data policy"):
        assert np.abs(base[name] - other[name]).max() > 1e-6, name


def test_a_prior_left_out_is_the_plants_and_a_stated_one_is_used():
    same = build_task(parse_config(raw_config(prior=None), "q.yaml"))
    np.testing.assert_array_equal(same.theta_nominal, nominal_theta(1.0, 0.15, 0.02, 9.81))
    told = build_task(parse_config(raw_config(), "q.yaml"))
    np.testing.assert_array_equal(told.theta_nominal, nominal_theta(0.9, 0.12, 0.02, 9.81))
    # the thrust bounds are in the prior's weight: the actuator's rating, which the controller knows
    np.testing.assert_allclose(told.u_lower[2], 0.3 * 0.9 * 9.81, rtol=1e-12)
    assert parse_config(raw_config(prior=None), "q.yaml").system.prior_is_the_plant
    assert not parse_config(raw_config(), "q.yaml").system.prior_is_the_plant


def attitude_propagation(task, theta) -> float:
    """max |d_t(θ)| over the flight in the attitude rows (the reference propagation term)."""
    A, B = task.model.matrices(theta)
    return float(np.abs(task.model.drift(A, B, task.horizon)[:, 6:8]).max())


def test_the_reference_attitudes_are_propagated_exactly_by_the_priors_own_model_only():
    plant_physics = nominal_theta(1.0, 0.15, 0.02, 9.81)  # the drag-free hover model of the true plant
    same = build_task(parse_config(raw_config(prior=None), "q.yaml"))
    assert attitude_propagation(same, same.theta_nominal) < 1e-12
    assert attitude_propagation(same, plant_physics) < 1e-12  # the prior is the plant here
    told = build_task(parse_config(raw_config(), "q.yaml"))
    assert attitude_propagation(told, told.theta_nominal) < 1e-12  # the feedforward inverts the prior's lag
    # ... which is not the plant's: the true lag does not follow the commanded attitudes
    assert attitude_propagation(told, plant_physics) > 1e-4


@pytest.mark.parametrize(
    "edit, field",
    [
        (lambda c: c["system"]["prior"].update(mass_kg=0.0), "system.prior.mass_kg"),
        (lambda c: c["system"]["prior"].update(attitude_lag_s=-0.1), "system.prior.attitude_lag_s"),
        (lambda c: c["system"].update(measurement_noise_std=-0.01), "system.measurement_noise_std"),
    ],
    ids=["mass", "lag", "noise"],
)
def test_a_bad_prior_or_noise_is_one_line_naming_the_field_exit_2_and_nothing_written(tmp_path, edit, field):
    raw = raw_config()
    edit(raw)
    path = tmp_path / "q.yaml"
    path.write_text(yaml.safe_dump(raw))
    before = sorted(tmp_path.rglob("*"))
    result = CliRunner().invoke(app, ["collect", "--config", str(path), "--data-root", str(tmp_path / "data")])
    assert result.exit_code == 2
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and field in lines[0] and "Traceback" not in result.output, result.output
    assert sorted(tmp_path.rglob("*")) == before


def test_a_prior_block_on_a_kind_without_one_is_refused(tmp_path):
    raw = yaml.safe_load((ROOT / "configs" / "smoke.yaml").read_text())
    raw["system"]["prior"] = copy.deepcopy(PRIOR)
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(raw))
    result = CliRunner().invoke(app, ["collect", "--config", str(path), "--data-root", str(tmp_path / "data")])
    assert result.exit_code == 2
    assert result.output.strip() == (
        f"spc: error: {path}: system.prior: the linear kind has no prior block (kind: quadrotor has one); remove it"
    )
