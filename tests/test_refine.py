"""Projected gradient, the box, L̂_∇ and Theorem 5's bound on problems with known answers."""

import numpy as np


def test_report_states_whether_a_probed_method_is_reproducible():
    import pandas as pd

    from spc_cli.report.sections import rounding_probe_lines

    diag = pd.DataFrame(
        {
            "seed": [4, 5, 4],
            "method": ["r-spc", "r-spc", "f-spc"],
            "eta_times_path_lipschitz": [1e9, 50.0, 0.1],
            "rounding_probe_parameter_change": [2e-2, 1e-11, np.nan],
            "rounding_probe_deployment_change": [5e-2, 1e-10, np.nan],
        }
    )
    (line,) = rounding_probe_lines(diag)  # f-spc stayed below the limit: no probe, no line
    assert "on 2/2 seeds" in line and "On 1 of them (seed 4) a result moved by more than 0.1%" in line
    diag.loc[0, ["rounding_probe_parameter_change", "rounding_probe_deployment_change"]] = [1e-8, 1e-8]
    (line,) = rounding_probe_lines(diag)
    assert "No result moved by more than 0.1%" in line


def test_the_report_tells_a_flat_valley_from_two_minima_and_from_a_reproduced_finding_of_no_minimum():
    import pandas as pd

    from spc_cli.report.sections import rounding_probe_lines

    diag = pd.DataFrame(
        {
            "seed": [0, 1, 2, 3],
            "method": ["diffctrl"] * 4,
            "eta_times_path_lipschitz": [np.nan] * 4,
            "rounding_probe_parameter_change": [5e-2, 1e-1, 2e-3, 1e-12],
            "rounding_probe_deployment_change": [4e-4, 3e-3, 2e-2, 1e-12],
            "rounding_probe_objective_change": [1e-11, 2e-9, 3e-4, 0.0],
            "rounding_chaotic": [True, True, True, False],
            "no_minimum_reproduced": [False, False, True, False],
        }
    )
    (line,) = rounding_probe_lines(diag)
    assert "On seeds 0, 1, 2 the result moved by more than 1e-06" in line
    # seeds 0 and 1 moved at an equal objective (≤ 1e-6): a flat valley, with the largest of their changes
    assert (
        "On seeds 0, 1 the objective at the two results agrees to 2.0e-09 (relative) while θ moved by up to 1.0e-01"
        in line
    )
    assert "On seed 2 the rerun found no minimum in Θ either" in line and "differ by up to" not in line
    diag.loc[2, "no_minimum_reproduced"] = False
    (line,) = rounding_probe_lines(diag)
    assert "On seed 2 the two results' objectives differ by up to 3.0e-04" in line and "no minimum" not in line
