"""Shared fixtures: small random LQ problems, the smoke config and one smoke run; make test's shards."""

from __future__ import annotations

import os

import numpy as np
import pytest

from spc_cli.lq import QuadraticCost
from spc_cli.surrogates import ScenarioSet
from tests.support.common import SMOKE, smoke_raw
from tests.support.mutation import order_for_mutant
from tests.support.shards import SHARD

#: the session fixture of one smoke run (below)
SHARED_RUN = "smoke_run"


def pytest_collection_modifyitems(config, items):
    """Under ``SPC_TEST_SHARD=k/n``, keep a share of the tests, alternating in the collection order.

    Alternate tests, not files: the end-to-end tests sit together in a few files, so alternating spreads them over
    the shards. The tests that read the shared smoke run all go to shard 0, so that the run is made once (a session
    fixture runs once in each shard that needs it); in exchange shard 0 takes a smaller share of the rest
    (:data:`FIRST_SHARD_WEIGHT`).
    """
    items[:] = order_for_mutant(items)  # under make mutate, a mutant's fastest tests first
    shard = os.environ.get(SHARD)
    if not shard:
        return
    try:
        k, n = (int(part) for part in shard.split("/"))
    except ValueError:
        raise pytest.UsageError(f"{SHARD}={shard!r}: expected k/n with 0 <= k < n, e.g. 0/2") from None
    if not 0 <= k < n:
        raise pytest.UsageError(f"{SHARD}={shard!r}: expected k/n with 0 <= k < n, e.g. 0/2")
    # the tests that read the one smoke run go together (the run is a session fixture: once per shard that needs it)
    shared = [item for item in items if SHARED_RUN in getattr(item, "fixturenames", ())]
    rest = [item for item in items if SHARED_RUN not in getattr(item, "fixturenames", ())]
    mine = {id(item) for item in shared} if k == 0 else set()
    mine |= {id(item) for item, shard in zip(rest, _rest_shards(len(rest), n), strict=True) if shard == k}
    config.hook.pytest_deselected(items=[item for item in items if id(item) not in mine])
    items[:] = [item for item in items if id(item) in mine]


#: shard 0's weight in the split of the tests that do not read the shared run (every other shard's: 1): it also
#: makes that run and runs its readers. Measured on 2 cores: at 1 (an even split) shard 0 took 189 s and shard 1
#: 126 s; at 0.5, 153 s and 180 s; at 0.6, 169 s and 164 s, then 160 s and 204 s with more tests; at 0.7, 126 s and
#: 188 s (a few end-to-end tests of 8-21 s dominate, so the split moves with them by some 20 s either way). With
#: tests/ in folders that mirror the package (collected folder by folder), still at 0.7: 223 s and 212 s, on 2
#: cores shared with a make reproduce (idle: not measured; the split, not the total, is what this weight sets)
FIRST_SHARD_WEIGHT = 0.7


def _rest_shards(count: int, n: int) -> list[int]:
    """The shard of each of ``count`` tests that do not read the shared run, alternating by weight: each goes to
    the shard with the lowest (tests so far + 1) / weight, the first in a tie (a weighted round robin)."""
    weights = [FIRST_SHARD_WEIGHT] + [1.0] * (n - 1)
    taken = [0] * n
    order = []
    for _ in range(count):
        k = min(range(n), key=lambda j: ((taken[j] + 1) / weights[j], j))
        taken[k] += 1
        order.append(k)
    return order


@pytest.fixture(scope="session")
def smoke_run(tmp_path_factory):
    """``spc run`` of the smoke config for seeds 0 and 1 (data/ and reports/smoke/ under one folder), shared by
    the tests that only read it."""
    from typer.testing import CliRunner

    from spc_cli.cli import app

    root = tmp_path_factory.mktemp("smoke")
    args = ["run", "--config", str(SMOKE), "--seeds", "0,1", "--data-root", str(root / "data")]
    result = CliRunner().invoke(app, [*args, "--out", str(root / "reports" / "smoke")])
    assert result.exit_code == 0, result.stderr
    return root


@pytest.fixture
def raw():
    """The smoke config as a dict for a test to edit (tests/systems/test_quadrotor.py has its own: smoke-quadrotor)."""
    return smoke_raw()


@pytest.fixture
def small_problem():
    """A random 3-state, 2-input system (one unstable mode), weights and scenarios with a bias."""
    rng = np.random.default_rng(7)
    n, m, T, N = 3, 2, 10, 5
    A = np.array([[1.05, 0.2, 0.0], [0.0, 0.9, 0.1], [0.1, 0.0, 0.8]])
    B = rng.normal(size=(n, m))
    Q = np.diag([1.0, 0.5, 2.0])
    cost = QuadraticCost(Q=Q, R=np.array([[0.3, 0.05], [0.05, 0.2]]), P=3.0 * np.eye(n))
    scenarios = ScenarioSet(x0=rng.normal(size=(N, n)), W=0.2 * rng.normal(size=(N, T, n)) + 0.05)
    return A, B, cost, scenarios
