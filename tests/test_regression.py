"""The committed reports/ must be what the code produces (stored reference, stated tolerance)."""

from __future__ import annotations

import pandas as pd
import pytest
from typer.testing import CliRunner

from spc_cli.cli import app

from .conftest import ROOT

# Same code, same seeds, same machine class: results agree to rounding. The tolerance
# allows for BLAS differences across machines, far below any effect a report discusses.
RTOL = 1e-7

# Methods whose iterates amplify rounding: r-spc's step exceeds the stability limit on its path
# (η·L_path ≫ 2 on every linear seed, reports/*/diagnostics.csv), so a change in the last bit of
# θ_emp moves its result far beyond RTOL (measured: 1e-13 in θ_emp moved linear-lag seed 4's V
# by a factor of 8). Its numbers are reproducible only with the same code, so it is held to the
# committed reports (same code) but not to the reference from before the compiled kernels.
ROUNDING_SENSITIVE = {"r-spc"}


def run_seeds(experiment: str, seeds: str, tmp_path) -> pd.DataFrame:
    out = tmp_path / "report"
    result = CliRunner().invoke(
        app,
        [
            "run",
            "--config",
            str(ROOT / "configs" / f"{experiment}.yaml"),
            "--seeds",
            seeds,
            "--data-root",
            str(tmp_path / "data"),
            "--out",
            str(out),
            "--quiet",
        ],
    )
    assert result.exit_code == 0, result.stderr
    return pd.read_csv(out / "per_seed.csv")


#: Since the quadrotor identification issue a plain controller name plans with no disturbance model; the
#: linear closed loops of the reference below planned with W̄. Their closed-loop metrics changed by that
#: design choice, not by the numerics; V, the prediction error and the flights are compared as before.
CLOSED_LOOP_METRICS = {"cl_cost", "rmse", "control_effort"}


def compare(
    fresh: pd.DataFrame,
    stored: pd.DataFrame,
    seeds: list[int],
    skip: set[str] = frozenset(),
    skip_metrics: set[str] = frozenset(),
) -> None:
    stored = stored[stored.seed.isin(seeds) & ~stored.method.isin(skip) & ~stored.metric.isin(skip_metrics)]
    fresh = fresh[~fresh.method.isin(skip) & ~fresh.metric.isin(skip_metrics)]
    stored, fresh = stored.reset_index(drop=True), fresh.reset_index(drop=True)
    pd.testing.assert_frame_equal(fresh, stored, rtol=RTOL, check_exact=False)


@pytest.fixture(scope="module", params=["linear-biased", "linear-lag"])
def seed0_run(request, tmp_path_factory):
    experiment = request.param
    return experiment, run_seeds(experiment, "0", tmp_path_factory.mktemp(experiment))


def test_seed0_reproduces_committed_report(seed0_run):
    experiment, fresh = seed0_run
    compare(fresh, pd.read_csv(ROOT / "reports" / experiment / "per_seed.csv"), [0])


def test_seed0_matches_the_results_from_before_the_compiled_kernels(seed0_run):
    # tests/reference/: seed 0 of the reports as the NumPy-loop code wrote them (commit 60157d2),
    # before the speed work; the compiled kernels must give the same results at RTOL
    experiment, fresh = seed0_run
    before = pd.read_csv(ROOT / "tests" / "reference" / f"{experiment}-seed0-before-compiled-kernels.csv")
    assert set(before.method) - ROUNDING_SENSITIVE <= set(fresh.method)
    compare(fresh, before, [0], skip=ROUNDING_SENSITIVE, skip_metrics=CLOSED_LOOP_METRICS)


@pytest.mark.slow
@pytest.mark.parametrize("experiment", ["linear-biased", "linear-lag"])
def test_all_seeds_reproduce_committed_report(experiment, tmp_path):
    fresh = run_seeds(experiment, "0,1,2", tmp_path)
    compare(fresh, pd.read_csv(ROOT / "reports" / experiment / "per_seed.csv"), [0, 1, 2])


@pytest.mark.slow
def test_quadrotor_seed0_reproduces_committed_report(tmp_path):
    fresh = run_seeds("quadrotor", "0", tmp_path)
    compare(fresh, pd.read_csv(ROOT / "reports" / "quadrotor" / "per_seed.csv"), [0])
