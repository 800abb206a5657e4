"""The task is built with its terminal weight: ``cost.P: dare`` is the DARE of θ_TPC, fixed when the task is built,
and no stage sees a task without it (there is no call to make first, and a built task cannot be changed)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import spc_cli.stages.common as common
from spc_cli import api
from spc_cli.config import load_config
from spc_cli.errors import ArtifactError, NumericalError
from spc_cli.lq import dare_terminal_weight
from spc_cli.stages.common import RunContext, load_theta
from spc_cli.systems import build_task
from tests.support.common import SMOKE, SMOKE_QUAD


def _near(task) -> np.ndarray:
    """A θ near the system's own (its truth, or its prior): an identified-like θ_TPC."""
    own = task.theta_true if task.theta_true is not None else task.theta_nominal
    return own * (1 + 0.02 * np.cos(np.arange(own.size)))


@pytest.mark.parametrize("path", [SMOKE, SMOKE_QUAD])
def test_the_task_is_built_with_the_dare_of_theta_tpc_and_cannot_be_changed(path):
    cfg = load_config(path)
    assert cfg.cost.P == "dare"
    own = build_task(cfg)
    theta = _near(own)
    task = build_task(cfg, theta_tpc=theta)
    Q, R = task.cost.Q, task.cost.R
    np.testing.assert_array_equal(task.cost.P, dare_terminal_weight(*task.model.matrices(theta), Q, R))
    np.testing.assert_array_equal(Q, own.cost.Q)
    assert not np.array_equal(task.cost.P, own.cost.P)  # the system's own DARE is another weight
    with pytest.raises(dataclasses.FrozenInstanceError):
        task.cost = own.cost  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        task.model = own.model  # type: ignore[misc]


def test_an_explicit_terminal_weight_needs_no_theta_tpc():
    cfg = load_config(SMOKE, ("cost.P=2.0",))
    task = build_task(cfg, theta_tpc=_near(build_task(cfg)))
    np.testing.assert_array_equal(task.cost.P, 2.0 * np.eye(task.cost.Q.shape[0]))


def test_a_dare_without_a_stabilizing_solution_is_the_same_one_line_error():
    cfg = load_config(SMOKE)
    n, m = cfg.dims[:2]
    unstabilizable = np.concatenate([(2.0 * np.eye(n)).ravel(), np.zeros(n * m)])  # A = 2 I, B = 0
    with pytest.raises(NumericalError) as caught:
        build_task(cfg, theta_tpc=unstabilizable)
    message = str(caught.value)
    assert "\n" not in message
    assert message.startswith("cost.P: dare: the DARE of θ_TPC has no stabilizing solution (")
    assert message.endswith("); give cost.P explicitly")


def test_before_identify_a_run_has_its_data_task_and_no_task(tmp_path):
    ctx = RunContext.create(load_config(SMOKE), SMOKE, 0, tmp_path, quiet=True)
    with pytest.raises(ArtifactError, match=r"identify/model\.npz: missing"):
        ctx.task  # noqa: B018 - the property is the check
    assert ctx.data_task.collect(np.random.default_rng(0), 2)[0].shape[0] == 2
    assert not hasattr(ctx, "bind_terminal_weight")  # nothing to call first


def test_no_stage_after_identify_sees_a_task_without_the_terminal_weight(tmp_path, monkeypatch):
    built: list[tuple[str, np.ndarray | None]] = []
    stage = ["?"]

    def recording(config, theta_tpc=None):
        built.append((stage[0], theta_tpc))
        return build_task(config, theta_tpc)

    monkeypatch.setattr(common, "build_task", recording)
    methods = {"refine": ["f-spc"], "evaluate": ["tpc", "f-spc"]}
    for name in ("collect", "identify", "build-scenarios", "refine", "evaluate"):
        stage[0] = name
        api.run_stage(name, SMOKE, workdir=tmp_path, methods=methods.get(name))
    ctx = RunContext.create(load_config(SMOKE), SMOKE, 0, tmp_path, quiet=True)
    theta_tpc = load_theta(ctx, ctx.model_path, "identify")
    later = [(name, theta) for name, theta in built if name not in ("collect", "identify")]
    assert {name for name, _ in later} == {"build-scenarios", "refine", "evaluate"}  # each built its task
    for name, theta in later:
        assert theta is not None, f"{name} built a task without θ_TPC"
        np.testing.assert_array_equal(theta, theta_tpc)
    assert all(theta is None for name, theta in built if name in ("collect", "identify"))
