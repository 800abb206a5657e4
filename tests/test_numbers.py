"""Numbers checked against independent computations: what a sign, index or factor mutant would change.

Each test computes its expectation another way (from the plant's own flights, by hand, or by the QP solver)
rather than restating the implementation.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from spc_cli.report import aggregate, format_mean_std, gap_closed


def test_aggregation_over_seeds_on_a_hand_made_table():
    per_seed = pd.DataFrame(
        {
            "seed": [0, 1, 2, 0, 1, 2, 0],
            "method": ["a", "a", "a", "b", "b", "b", "c"],
            "metric": ["V"] * 7,
            "value": [1.0, 2.0, 4.0, 3.0, np.nan, 5.0, 7.0],
        }
    )
    rows = aggregate(per_seed).set_index("method")
    assert rows.loc["a", "mean"] == pytest.approx(7 / 3)
    assert rows.loc["a", "std"] == pytest.approx(np.sqrt(((1 - 7 / 3) ** 2 + (2 - 7 / 3) ** 2 + (4 - 7 / 3) ** 2) / 2))
    assert rows.loc["a", "median"] == 2.0 and rows.loc["a", "n_seeds"] == 3
    # a seed without a value is not counted: mean and sample std over the seeds that have one
    assert rows.loc["b", "n_seeds"] == 2 and rows.loc["b", "mean"] == 4.0
    assert rows.loc["b", "std"] == pytest.approx(np.sqrt(2.0))
    assert rows.loc["c", "std"] == 0.0 and format_mean_std(7.0, 0.0, 1) == "7"
    # the gap closed: 1 at the reference, 0 at the baseline, negative when worse, undefined without a gap
    share = gap_closed(pd.Series([10.0, 10.0, 10.0, 3.0]), pd.Series([4.0, 10.0, 13.0, 6.0]), pd.Series([4.0] * 4))
    np.testing.assert_allclose(share.to_numpy()[:3], [1.0, 0.0, -0.5])
    assert np.isnan(share.iloc[3])
