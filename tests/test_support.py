"""The tests' own tools (tests/support/): the benchmark's references compute the same numbers as the fast paths
(timings live in `make bench`), and `make mutate` refuses bad input with one line (issue 17)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from spc_cli.surrogates import spc_surrogate
from tests.support.bench_probe import probe_section
from tests.support.benchmarks import _quadrotor_problem, bench_mpc_step, dense_reference_gradient, numpy_loop_gradient
from tests.support.common import ROOT
from tests.support.mutation import (
    CORE_MODULES,
    STATS,
    MutantSources,
    MutateError,
    fastest_first,
    forget_kills_by,
    module_of,
    parse_modules,
    prune_copies,
    require_clean_tree,
    unjudged_in,
)

# ---- The benchmark's references compute the same numbers as the fast paths (timings live in `make bench`).


def test_dense_reference_gradient_equals_the_adjoint_path():
    model, theta, theta_emp, sc, cost = _quadrotor_problem(30, 5)
    fast = spc_surrogate(model, theta, theta_emp, sc, cost).gradient
    dense = dense_reference_gradient(model, theta, theta_emp, sc, cost)
    np.testing.assert_allclose(dense, fast, rtol=1e-8, atol=1e-10 * np.abs(fast).max())


def test_mpc_step_variants_agree_at_solver_tolerance():
    rows = bench_mpc_step(ROOT / "configs" / "smoke-quadrotor.yaml", repeats=1)
    assert {r["variant"] for r in rows} == {"new solver per step", "clarabel update", "fast path"}
    for r in rows:
        assert r["max_du_vs_update"] < 1e-6


def test_numpy_loop_baseline_equals_the_compiled_kernels():
    model, theta, theta_emp, sc, cost = _quadrotor_problem(40, 6)
    compiled = spc_surrogate(model, theta, theta_emp, sc, cost)
    value, gradient = numpy_loop_gradient(model, theta, theta_emp, sc, cost)
    np.testing.assert_allclose(value, compiled.value, rtol=1e-12)
    np.testing.assert_allclose(gradient, compiled.gradient, rtol=1e-10, atol=1e-12 * np.abs(gradient).max())


def test_exact_active_set_never_costs_more_than_clarabel_on_binding_qps():
    from tests.support.benchmarks import bench_bounded_qp

    rows = bench_bounded_qp(ROOT / "configs" / "smoke-quadrotor.yaml", count=15, repeats=1)
    assert {r["variant"] for r in rows} == {"clarabel update", "exact active set"}
    assert rows[0]["size"] > 0  # some QPs had binding bounds
    assert all(r["exact_cost_not_higher_share"] == 1.0 for r in rows)


def test_the_compiled_box_qp_loop_ends_where_its_numpy_loop_does_on_binding_qps():
    from tests.support.benchmarks import _box_qp_loop_section, bench_box_qp_loop

    rows = bench_box_qp_loop(ROOT / "configs" / "smoke-quadrotor.yaml", count=15, repeats=1)
    assert [r["variant"] for r in rows] == ["compiled (Cholesky)", "NumPy loop (LU)"]
    assert rows[0]["size"] > 0 and all(r["same_active_set_share"] == 1.0 for r in rows)
    assert rows[0]["max_du_vs_update"] < 1e-9
    import pandas as pd

    assert "| compiled (Cholesky) |" in "\n".join(_box_qp_loop_section(pd.DataFrame(rows)))


def test_step_rule_rows_and_table_on_a_tiny_run():
    """L-BFGS-B beside Armijo on the smoke config: both rules per method, and a table of the stated columns."""
    import pandas as pd

    from tests.support.benchmarks import STEP_RULE_COLUMNS, _step_rule_section, bench_step_rules, skipped_step_rules

    config = ROOT / "configs" / "smoke.yaml"
    rows = bench_step_rules(config, ("plan-only", "f-spc"), max_evaluations=200, repeats=1, log=lambda _m: None)
    assert [(r["method"], r["rule"]) for r in rows] == [
        ("plan-only", "lbfgs"),
        ("plan-only", "armijo"),
        ("f-spc", "lbfgs"),
        ("f-spc", "armijo"),
    ]
    for lbfgs, armijo in (rows[:2], rows[2:]):
        assert armijo["evaluations"] / lbfgs["evaluations"] == lbfgs["evaluations_ratio"] == armijo["evaluations_ratio"]
        for r in (lbfgs, armijo):
            assert r["evaluations"] <= 200 + 5 and r["iterations"] <= r["evaluations"]
            assert np.isfinite(r["final_objective"]) and r["wall_s"] > 0 and r["stop_detail"]
    rows += skipped_step_rules(ROOT / "configs" / "smoke-quadrotor.yaml", ("diffctrl",), "not run with --quick")
    md = _step_rule_section(pd.DataFrame(rows))
    header = next(i for i, line in enumerate(md) if line.startswith("| experiment |"))
    assert md[header] == "| " + " | ".join(STEP_RULE_COLUMNS) + " |"
    table = [line for line in md[header + 2 :] if line.startswith("|")]
    assert [line.split(" | ")[1] for line in table] == ["plan-only", "f-spc"]  # the skipped method: no row
    assert all(line.count("|") == len(STEP_RULE_COLUMNS) + 1 for line in table)
    assert any(line.startswith("- plan-only (smoke): L-BFGS-B") for line in md)
    assert "Skipped: smoke-quadrotor diffctrl: not run with --quick." in md


def test_step_rule_method_slower_than_the_limit_is_skipped_and_said():
    from tests.support.benchmarks import bench_step_rules

    config = ROOT / "configs" / "smoke.yaml"
    rows = bench_step_rules(config, ("plan-only",), 50, 1, evaluation_limit_s=0.0, log=lambda _m: None)
    assert len(rows) == 1 and "rule" not in rows[0]
    assert rows[0]["skipped"].startswith("one objective evaluation takes")


def test_step_rule_ratio_texts_mark_the_bounds_of_budget_stops():
    from tests.support.benchmarks import _fewer_text, _ratio_text

    assert _ratio_text(3.0, "evaluation-limit", "converged") == "≥ 3×"
    assert _ratio_text(0.5, "converged", "iteration-limit") == "≤ 0.5×"
    assert _ratio_text(2.0, "evaluation-limit", "evaluation-limit") == "2×"
    assert _fewer_text("evaluations", "≥ 3×", 3.0) == "≥ 3× fewer evaluations"
    assert _fewer_text("evaluations", "0.5×", 0.5) == "2× more evaluations"
    assert _fewer_text("time", "≥ 0.8×", 0.8) == "≤ 1.2× more time"
    assert _fewer_text("evaluations", "1×", 1.002) == "about as many evaluations"


def test_the_stage_times_say_when_their_manifests_are_not_one_runs(tmp_path):
    import json

    from tests.support.benchmarks import _stage_section, stage_times

    def manifest(experiment: str, stage: str, code: str, seconds: float) -> None:
        path = tmp_path / experiment / "seed-0" / stage / "manifest.json"
        path.parent.mkdir(parents=True)
        path.write_text(json.dumps({"stage": stage, "wall_time_s": seconds, "code_hash": code * 64}))

    manifest("a", "collect", "1", 2.0)
    manifest("b", "collect", "1", 3.0)
    one_run = "\n".join(_stage_section(stage_times(tmp_path), tmp_path))
    assert "Sum of stage times: 5 s" in one_run and "not one run's" not in one_run
    manifest("b", "refine", "2", 4.0)
    mixed = "\n".join(_stage_section(stage_times(tmp_path), tmp_path))
    assert f"not one run's: by the code hash each records, a by {'1' * 12}; b by {'1' * 12},{'2' * 12}." in mixed


# ---- make mutate refuses bad input with one line (issue 17): an unknown module, a dirty tree, a bad budget.


def test_an_unknown_module_is_refused_naming_it_and_the_known_ones():
    with pytest.raises(MutateError, match=r"no core module 'kernel'.*lq, kernels"):
        parse_modules("lq,kernel")
    assert parse_modules("sysid, lq") == ["lq", "sysid"]  # the core's order, whatever the order asked
    assert parse_modules("all") == list(CORE_MODULES)


def test_a_dirty_tree_is_refused_and_a_clean_one_gives_its_commit(tmp_path):
    def git(*args):
        subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True)

    git("init", "-q")
    (tmp_path / "core.py").write_text("x = 1\n")
    git("add", "core.py")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "one")
    assert len(require_clean_tree(tmp_path)) >= 7
    (tmp_path / "core.py").write_text("x = 2\n")
    with pytest.raises(MutateError, match=r"uncommitted changes \(core\.py\)"):
        require_clean_tree(tmp_path)


def test_the_command_line_gives_one_line_and_exit_2_on_bad_input():
    run = subprocess.run(
        [sys.executable, "-m", "tests.support.mutation", "--modules", "nope", "--budget-s", "1"],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 2
    assert run.stdout == "" and run.stderr.count("\n") == 1 and "nope" in run.stderr


def test_a_subset_resumes_with_the_mutants_of_its_modules_that_have_no_verdict():
    verdicts = {
        "spc_cli.lq.a__mutmut_1": ("spc_cli/lq.py", None),
        "spc_cli.lq.a__mutmut_2": ("spc_cli/lq.py", 1),
        "spc_cli.optim.box.b__mutmut_1": ("spc_cli/optim/box.py", None),
        "spc_cli.optim.rules.c__mutmut_1": ("spc_cli/optim/rules.py", 0),
        "spc_cli.mpc.d__mutmut_1": ("spc_cli/mpc.py", None),
    }
    assert unjudged_in(["lq", "optim"], verdicts) == ["spc_cli.lq.a__mutmut_1", "spc_cli.optim.box.b__mutmut_1"]
    assert unjudged_in(["box_qp"], verdicts) == []


def test_a_test_file_gone_from_the_repo_leaves_mutants_and_the_kills_its_tests_may_have_made_are_judged_again(
    tmp_path,
):
    root, mutants = tmp_path / "repo", tmp_path / "repo" / "mutants"
    for path in ("tests/core/test_kept.py", "configs/a.yaml"):
        (root / path).parent.mkdir(parents=True, exist_ok=True)
        (root / path).write_text("")
    for path in (
        "tests/core/test_kept.py",
        "tests/core/test_merged.py",
        "tests/core/__pycache__/x.pyc",
        "configs/a.yaml",
        "configs/old.yaml",
    ):
        (mutants / path).parent.mkdir(parents=True, exist_ok=True)
        (mutants / path).write_text("")
    assert prune_copies(root, mutants) == ["tests/core/test_merged.py", "configs/old.yaml"]
    assert (mutants / "tests/core/test_kept.py").exists() and (mutants / "tests/core/__pycache__/x.pyc").exists()
    assert not (mutants / "tests/core/test_merged.py").exists() and not (mutants / "configs/old.yaml").exists()

    kept, merged = "tests/core/test_kept.py::test_a", "tests/core/test_merged.py::test_b"
    (mutants / STATS).write_text(
        json.dumps(
            {
                "tests_by_mangled_function_name": {"spc_cli.mpc.f": [kept, merged], "spc_cli.mpc.xǁCǁg": [kept]},
                "duration_by_test": {kept: 0.1, merged: 40.0},
            }
        )
    )
    meta = mutants / "spc_cli" / "mpc.py.meta"
    meta.parent.mkdir(parents=True)
    codes = {
        "spc_cli.mpc.f__mutmut_1": 1,
        "spc_cli.mpc.f__mutmut_2": 0,
        "spc_cli.mpc.f__mutmut_3": None,
        "spc_cli.mpc.xǁCǁg__mutmut_1": 1,
    }
    meta.write_text(json.dumps({"exit_code_by_key": codes, "durations_by_key": {}}))
    assert forget_kills_by(["tests/core/test_merged.py"], mutants) == 1
    after = json.loads(meta.read_text())
    # f's kill may have been the merged file's test: judged again; its survivor stays one, g never ran that test
    assert after["exit_code_by_key"] == {**codes, "spc_cli.mpc.f__mutmut_1": None}
    assert after["durations_by_key"] == {}
    stats = json.loads((mutants / STATS).read_text())
    assert stats["tests_by_mangled_function_name"] == {"spc_cli.mpc.f": [kept], "spc_cli.mpc.xǁCǁg": [kept]}
    assert stats["duration_by_test"] == {kept: 0.1}


def test_a_mutants_tests_run_module_by_module_the_cheapest_first():
    class Item:
        def __init__(self, nodeid):
            self.nodeid = nodeid

    durations = {"a.py::slow": 40.0, "a.py::fast": 0.2, "b.py::x": 1.0, "b.py::y": 2.0, "c.py::z": 5.0}
    items = [Item(n) for n in ("a.py::slow", "c.py::new", "b.py::y", "a.py::fast", "b.py::x", "c.py::z")]
    order = [item.nodeid for item in fastest_first(items, durations)]
    # b (mean 1.5 s) before a (20.1 s) before c (z and an unrecorded test, costed above the slowest: 23 s)
    assert order == ["b.py::x", "b.py::y", "a.py::fast", "a.py::slow", "c.py::z", "c.py::new"]
    assert sorted(order) == sorted(item.nodeid for item in items)


def test_each_source_path_belongs_to_one_core_module():
    assert module_of("spc_cli/systems/quadrotor.py") == "systems"
    assert module_of("spc_cli/systems/plugin.py") is None  # the loader, not numerics
    assert module_of("spc_cli/report/aggregation.py") == "aggregation"
    assert module_of("spc_cli/report/sections.py") is None
    assert module_of("spc_cli/lq.py") == "lq"


def test_a_survivors_line_shows_the_changed_code_against_the_original(tmp_path):
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "core.py").write_text(
        "def x_gain__mutmut_orig(a):\n    b = 2 * a\n    return b + 1\n\n"
        "def x_gain__mutmut_3(a):\n    b = 2 / a\n    return b + 1\n"
    )
    diff = MutantSources(tmp_path).diff("pkg.core.x_gain__mutmut_3", "pkg/core.py")
    assert diff == "- b = 2 * a / + b = 2 / a"


# ---- make bench's rounding-probe section (tests/support/bench_probe.py): its table and its sentence on whether the
# two ways wrote the same numbers, from the rows


def _probe_rows(same: bool) -> pd.DataFrame:
    return pd.DataFrame(
        [
            {
                "benchmark": "probe_beside",
                "variant": "linear-lag refine",
                "fast_s": 20.0,
                "reference_s": 34.0,
                "ratio": 1.7,
                "same_numbers": same,
                "methods": 5,
            },
            {
                "benchmark": "probe_beside",
                "variant": "linear-lag evaluate",
                "fast_s": 5.0,
                "reference_s": 8.0,
                "ratio": 1.6,
                "same_numbers": True,
                "methods": 5,
            },
            {"benchmark": "kernels", "variant": "refine gradient", "fast_s": 1.0},
        ]  # fmt: skip
    )


def test_the_section_tabulates_both_stages_and_says_the_numbers_are_the_same():
    md = "\n".join(probe_section(_probe_rows(same=True)))
    assert "| linear-lag refine | 20.0 | 34.0 | 1.70× |" in md and "| linear-lag evaluate | 5.0 | 8.0 | 1.60× |" in md
    assert "(5 methods)" in md and "is the same." in md and "NOT" not in md
    assert "refine gradient" not in md  # another benchmark's row is not this section's


def test_the_section_says_so_when_one_stage_wrote_other_numbers():
    assert "is NOT the same." in "\n".join(probe_section(_probe_rows(same=False)))


def test_no_probe_section_without_its_rows():
    assert probe_section(_probe_rows(True)[lambda f: f.benchmark == "kernels"]) == []
