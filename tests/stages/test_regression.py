"""The committed reports/ must be what the code produces (stored reference, stated tolerance)."""

from __future__ import annotations

import json

import pandas as pd
import pytest
from typer.testing import CliRunner

from spc_cli.cli import app
from tests.support.common import ROOT

pytestmark = pytest.mark.end_to_end


# Same code, same seeds: every number that counts agrees to this on any CPU and BLAS build (the promise of the
# reports), far below any effect a report discusses. The ones the rounding probe found chaotic (a rerun under
# another BLAS kernel, from a start perturbed by 1e-12, or the second evaluation of a controller there at the
# rerun's θ, moved them by more than REPRODUCIBLE_RELATIVE) are
# marked in the committed diagnostics.csv and left out of this strict comparison, as they are left out of every
# verdict. CI runs this test a second time under OPENBLAS_CORETYPE=Prescott.
RTOL = 1e-6


# Methods whose iterates amplify rounding: r-spc's step exceeds the stability limit on its path
# (η·L_path ≫ 2 on every linear seed, reports/*/diagnostics.csv), so a change in the last bit of
# θ_emp moves its result far beyond RTOL (measured: 1e-13 in θ_emp moved linear-lag seed 4's V
# by a factor of 8). Its numbers are reproducible only with the same code, so it is held to the
# committed reports (same code) but not to the reference from before the compiled kernels.
ROUNDING_SENSITIVE = {"r-spc"}


#: make test's share of the comparison: one method of each kind (a smooth surrogate, a penalized fit, the
#: non-smooth DiffCtrl loss, an on-policy method, least squares, the reference), each computed exactly as in the
#: full run (a method's numbers do not depend on which others run: each has its own random streams)
FAST_METHODS = ["plan-only", "cw-reg", "diffctrl", "r-spc", "pw-ls", "ceiling"]


#: the Gymnasium pendulum's share: the same kinds but the ceiling (a plant of steps has no exact gradient of V),
#: beside TPC and the prior (no oracle either)
GYM_FAST_METHODS = ["plan-only", "cw-reg", "diffctrl", "r-spc", "pw-ls"]


def run_seeds(
    experiment: str, seeds: str, tmp_path, methods: list[str] | None = None, given: tuple[str, ...] = ("tpc", "oracle")
) -> pd.DataFrame:
    # the rounding probe only adds diagnostics (it reruns each method and writes nothing of the rerun): the
    # per-seed numbers compared here are the same without it, at half the cost
    out = tmp_path / "report"
    subset = []
    if methods is not None:
        subset = [
            *("--set", f"refine.methods=[{','.join(methods)}]"),
            *("--set", f"evaluate.methods=[{given[0]},{','.join(methods)},{','.join(given[1:])}]"),
            *("--set", "refine.lipschitz_ablation=false"),
            *("--set", "refine.cw_reg.sweep=[]"),
            *("--set", "refine.pc_diffctrl.sweep=[]"),
        ]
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
            "--set",
            "refine.rounding_probe=false",
            *subset,
            "--no-figures",  # the numbers only
            "--quiet",
        ],
    )
    assert result.exit_code == 0, result.stderr
    return pd.read_csv(out / "per_seed.csv")


def chaotic_rows(experiment: str) -> set[tuple[int, str]]:
    """(seed, model) pairs of the committed diagnostics.csv that the rounding probe found rounding-chaotic."""
    diag = pd.read_csv(ROOT / "reports" / experiment / "diagnostics.csv")
    if "rounding_chaotic" not in diag:
        return set()
    flagged = diag[diag.rounding_chaotic.fillna(False).astype(bool)]
    rows = {(int(seed), str(method)) for seed, method in zip(flagged.seed, flagged.method, strict=True)}
    # the given models (TPC, the prior, the oracle) whose second evaluation moved a number on a seed
    for seed, names in zip(diag.seed, diag.get("given_rounding_chaotic", pd.Series(dtype=object)), strict=False):
        rows.update((int(seed), n.split("+")[0]) for n in str(names).split(", ") if n and n != "nan")
    return rows


def compare(fresh: pd.DataFrame, stored: pd.DataFrame, seeds: list[int], chaotic: set[tuple[int, str]]) -> None:
    """The fresh per_seed rows equal the stored ones to RTOL, but for the rows of rounding-chaotic models.

    A controller's rows belong to its model (``f-spc+preview`` to ``f-spc``); a chaotic model's rows are still
    required to be there, with the same metrics, just not to the digit.
    """

    def strict(frame):
        model = frame.method.str.split("+").str[0]
        keep = [(int(seed), m) not in chaotic for seed, m in zip(frame.seed, model, strict=True)]
        return frame[keep].reset_index(drop=True)

    stored = stored[stored.seed.isin(seeds) & stored.method.isin(set(fresh.method))].reset_index(drop=True)
    assert list(zip(fresh.method, fresh.metric, strict=True)) == list(zip(stored.method, stored.metric, strict=True))
    fresh, stored = strict(fresh), strict(stored)
    # a share of a gap is on the scale of 1: to RTOL absolute (a closed form that equals TPC closes ±1e-14 of it)
    share = (fresh.metric == "gap_closed").to_numpy()
    pd.testing.assert_frame_equal(fresh[~share], stored[~share], rtol=RTOL, check_exact=False)
    pd.testing.assert_frame_equal(fresh[share], stored[share], rtol=0, atol=RTOL, check_exact=False)


@pytest.fixture(scope="module", params=["linear-biased", "linear-lag"])
def seed0_run(request, tmp_path_factory):
    experiment = request.param
    return experiment, run_seeds(experiment, "0", tmp_path_factory.mktemp(experiment), FAST_METHODS)


def test_seed0_reproduces_committed_report(seed0_run):
    experiment, fresh = seed0_run
    compare(fresh, pd.read_csv(ROOT / "reports" / experiment / "per_seed.csv"), [0], chaotic_rows(experiment))


def test_a_gymnasium_seed_reproduces_its_committed_report(tmp_path):
    """Gymnasium's pendulum, seed 0, one method of each kind: the plant is the environment's own steps (a
    MuJoCo or classic-control loop, not a matrix), the rest as on the linear benchmarks."""
    fresh = run_seeds("gym-pendulum", "0", tmp_path, GYM_FAST_METHODS, given=("tpc", "nominal"))
    compare(fresh, pd.read_csv(ROOT / "reports" / "gym-pendulum" / "per_seed.csv"), [0], chaotic_rows("gym-pendulum"))


@pytest.mark.slow
@pytest.mark.parametrize("experiment", ["linear-biased", "linear-lag"])
def test_all_seeds_reproduce_committed_report(experiment, tmp_path):
    fresh = run_seeds(experiment, "0,1,2", tmp_path)
    compare(fresh, pd.read_csv(ROOT / "reports" / experiment / "per_seed.csv"), [0, 1, 2], chaotic_rows(experiment))


@pytest.mark.slow
def test_quadrotor_seed0_reproduces_committed_report(tmp_path):
    fresh = run_seeds("quadrotor", "0", tmp_path)
    compare(fresh, pd.read_csv(ROOT / "reports" / "quadrotor" / "per_seed.csv"), [0], chaotic_rows("quadrotor"))


@pytest.mark.parametrize("experiment", ["linear-biased", "linear-lag"])
def test_the_lipschitz_reading_reproduces_the_first_builds_rows(experiment, tmp_path):
    # tests/reference/: seed 0 of the reports as the NumPy-loop code wrote them (commit 60157d2), before the
    # compiled kernels and before the converged optimizer. Then every method ran η = 1/L̂_∇ in θ's own units with
    # an isotropic probe, and cost.P: dare meant the DARE of the true (A, B). With those three settings given
    # explicitly, each <method>@lipschitz row must give the V and the prediction error its plain row had then.
    import numpy as np
    import scipy.linalg
    import yaml

    raw = yaml.safe_load((ROOT / "configs" / f"{experiment}.yaml").read_text())
    A, B = np.array(raw["system"]["A"]), np.array(raw["system"]["B"])
    n, m = B.shape
    P = scipy.linalg.solve_discrete_are(A, B, raw["cost"]["Q"] * np.eye(n), raw["cost"]["R"] * np.eye(m))
    raw["cost"]["P"] = (0.5 * (P + P.T)).tolist()
    raw["refine"]["optimizer"]["lipschitz_probe_mode"] = "isotropic"
    raw["refine"]["optimizer"]["scaling"] = "none"  # a reading keeps the optimizer's coordinates; then: θ's
    raw["refine"]["methods"].remove("ceiling")
    raw["evaluate"]["methods"].remove("ceiling")
    raw["refine"]["rounding_probe"] = False  # it adds diagnostics only
    path = tmp_path / f"{experiment}.yaml"
    path.write_text(yaml.safe_dump(raw))
    # only the rows compared: the readings (not their converged runs), iter-LS, TPC and the oracle
    readings = [f"{m}@lipschitz" for m in ("f-spc", "u-spc", "plan-only", "cw-reg", "diffctrl", "u-spc-onpolicy")]
    common = ["--config", str(path), "--seeds", "0", "--data-root", str(tmp_path / "data"), "--quiet"]
    for stage in ("collect", "identify", "build-scenarios"):
        assert CliRunner().invoke(app, [stage, *common]).exit_code == 0
    for stage, methods in (("refine", [*readings, "iter-ls"]), ("evaluate", ["tpc", "oracle", "iter-ls", *readings])):
        result = CliRunner().invoke(app, [stage, *common, *[arg for m in methods for arg in ("-m", m)]])
        assert result.exit_code == 0, result.stderr
    run = tmp_path / "data" / experiment / "seed-0" / "evaluate"
    fresh = {
        (m, metric): json.loads((run / m / "metrics.json").read_text())[metric]
        for m in ["tpc", "oracle", "iter-ls", *readings]
        for metric in ("deployment_cost", "pred_mse")
    }
    before = pd.read_csv(ROOT / "tests" / "support" / "reference" / f"{experiment}-seed0-before-compiled-kernels.csv")
    compared = 0
    for row in before[before.metric.isin(["deployment_cost", "pred_mse"])].itertuples():
        if row.method in ROUNDING_SENSITIVE or row.method.startswith("cw-reg@"):
            continue  # the λ sweep points now run the converged optimizer only
        name = row.method if row.method in ("tpc", "oracle", "iter-ls") else f"{row.method}@lipschitz"
        np.testing.assert_allclose(fresh[(name, row.metric)], row.value, rtol=RTOL, err_msg=f"{name} {row.metric}")
        compared += 1
    assert compared == 2 * 9  # tpc, oracle, iter-ls and six refine methods
