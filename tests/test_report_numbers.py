"""The report's aggregation keeps the config's method order, and a zero gap closes nothing (NaN, not ±inf)."""

from __future__ import annotations

import pandas as pd

from spc_cli.report import aggregate, gap_closed


def test_results_rows_keep_the_order_in_which_methods_and_metrics_first_appear():
    methods = ["tpc", "oracle", "f-spc", "cw-reg"]  # the config's order, not the alphabet's
    per_seed = pd.DataFrame(
        [(seed, method, metric, float(seed + k)) for seed in (0, 1) for k, method in enumerate(methods)
         for metric in ("V", "rmse")],
        columns=["seed", "method", "metric", "value"],
    )  # fmt: skip
    rows = aggregate(per_seed)
    assert list(rows["method"]) == [m for m in methods for _ in (0, 1)]
    assert list(rows["metric"]) == ["V", "rmse"] * len(methods)


def test_a_seed_without_a_gap_closes_nothing():
    # baseline = reference: no gap, whatever the method did (NaN, never a division by zero's ±inf)
    share = gap_closed(pd.Series([4.0, 4.0, 4.0]), pd.Series([3.0, 4.0, 5.0]), pd.Series([4.0, 4.0, 4.0]))
    assert share.isna().all()
