"""The evaluate stage flies each controller once per run: a method with the same θ, weights and treatment as one
before it reads that one's V and flights, names it (``same_controller_as``), and its numbers are those of flying
it again, to the last bit."""

from __future__ import annotations

import time

import numpy as np
import pytest

from spc_cli.config import load_config
from spc_cli.stages import evaluate
from spc_cli.stages.common import RunContext
from tests.support.cli import stage
from tests.support.common import SMOKE, SMOKE_QUAD

#: what differs between two evaluations of one controller: the clock, and whose flights they are
NOT_COMPARED = ("method", "wall_time_s", "qp_solve_time_s", "same_controller_as")


def _numbers(metrics: dict) -> dict:
    return {k: v for k, v in metrics.items() if k not in NOT_COMPARED}


def _rollout(nominal) -> list[np.ndarray]:
    return [a for f in nominal.flights for a in (f.E, f.U, f.dU)]


def _evaluate(ctx, method, source, data):
    metrics, nominal, _ = evaluate._evaluate(ctx, method, source, data, time.perf_counter())
    return metrics, nominal


def _assert_same_numbers(shared, fresh):
    assert _numbers(shared[0]) == _numbers(fresh[0])
    for a, b in zip(_rollout(shared[1]), _rollout(fresh[1]), strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.end_to_end
def test_a_second_method_with_the_same_model_reads_the_first_ones_flights_and_gets_the_same_numbers(smoke_run):
    cfg = load_config(SMOKE)
    ctx = RunContext.create(cfg, SMOKE, 0, smoke_run / "data" / "smoke" / "seed-0", quiet=True)
    data = evaluate._evaluation_data(ctx)
    tpc, fspc = evaluate.method_model(ctx, "tpc"), evaluate.method_model(ctx, "f-spc")
    assert not np.array_equal(tpc[0], fspc[0])
    first = _evaluate(ctx, "tpc", tpc, data)
    assert first[0]["same_controller_as"] is None
    other = _evaluate(ctx, "f-spc", fspc, data)  # another θ: flown anew
    assert other[0]["same_controller_as"] is None and other[0]["rmse"] != first[0]["rmse"]
    shared = _evaluate(ctx, "pw-ls", tpc, data)  # θ_TPC under another method's name
    assert shared[0]["same_controller_as"] == "tpc" and shared[1] is first[1]
    fresh = _evaluate(ctx, "pw-ls", tpc, evaluate._evaluation_data(ctx))  # the same, in a run of its own
    assert fresh[0]["same_controller_as"] is None
    _assert_same_numbers(shared, fresh)
    _assert_same_numbers(shared, ({**first[0], "n_plant_flights": shared[0]["n_plant_flights"]}, first[1]))


@pytest.mark.end_to_end
def test_a_nominal_condition_only_method_reads_the_nominal_flights_of_the_same_controller(tmp_path):
    for name in ("collect", "identify", "build-scenarios"):
        assert stage(name, tmp_path, SMOKE_QUAD).exit_code == 0
    cfg = load_config(SMOKE_QUAD)
    ctx = RunContext.create(cfg, SMOKE_QUAD, 0, tmp_path, quiet=True)
    data = evaluate._evaluation_data(ctx)
    assert len(data.conditions) > 1
    tpc = evaluate.method_model(ctx, "tpc")
    first = _evaluate(ctx, "tpc", tpc, data)
    assert list(first[0]["conditions"]) == [c.name for c in data.conditions]
    # a λ-sweep point flies the nominal condition alone: with θ_TPC, it is tpc's nominal flights
    point = "cw-reg@0.1"
    assert cfg.nominal_condition_only(point) and cfg.disturbance_mode(point) == cfg.disturbance_mode("tpc")
    shared = _evaluate(ctx, point, tpc, data)
    assert shared[0]["same_controller_as"] == "tpc" and list(shared[0]["conditions"]) == [data.conditions[0].name]
    nominal = data.conditions[0].name
    assert shared[0]["conditions"][nominal] == first[0]["conditions"][nominal]
    _assert_same_numbers(shared, _evaluate(ctx, point, tpc, evaluate._evaluation_data(ctx)))
