"""The methods' registry and names (spc_cli/methods/__init__.py, base.py): every registered method is whole
(as scikit-learn's ``parametrize_with_checks`` is for estimators), every refine method builds on the smoke
config, solves and returns what the report reads, and method names parse once and round trip."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from spc_cli.cli import app
from spc_cli.config import RefineConfig, load_config
from spc_cli.methods import METHOD_UNITS, REFINE_SECTIONS, MethodResult, MethodUnit, split_method, unit_of
from spc_cli.methods.base import DescriptionInputs
from spc_cli.methods.run import run_method
from spc_cli.stages.common import RunContext
from spc_cli.stages.refine import method_inputs
from tests.support.common import SMOKE, SMOKE_QUAD

#: every refine method of the registry at once on the smoke config: the judge's budget fits in two updates of
#: two flights, the sweeps are off (a sweep point is its method at another λ), no probe (its own tests)
EVERY_METHOD = (
    "refine.methods=[" + ",".join(name for name, unit in METHOD_UNITS.items() if unit.info.refined) + "]",
    "refine.rollout_diffctrl.judge_flights=2",
    "refine.onpolicy.updates=3",
    "refine.cw_reg.sweep=[]",
    "refine.rounding_probe=false",
    "evaluate.methods=[tpc]",
)


#: the trace columns and diagnostics every method gives the report
TRACE_COLUMNS = {"iter", "loss", "deployment_cost", "theta_emp_updated", "step", "on_boundary_fraction"}
DIAGNOSTICS = {
    "result_counts",
    "stop_reason",
    "iterations",
    "rule",
    "diagnosis",
    "surrogate_initial",
    "surrogate_final",
    "theta_relative_change",
    "covered_by_theory",
    "tpc_outside_theta",
    "nominal_outside_theta",
}


@pytest.mark.parametrize("unit", METHOD_UNITS.values(), ids=list(METHOD_UNITS))
def test_every_method_is_whole(unit: MethodUnit):
    info = unit.info
    if not info.refined:  # TPC, the prior, the truth: evaluate reads their θ from where it is
        assert unit.build is None and unit.solve is None and info.theta_source in ("identify", "prior", "truth")
    elif info.step_rule:  # the shared projected-gradient driver solves what it builds
        assert unit.build is not None and unit.solve is None and info.theta_source == ""
    else:  # a closed form solves from its inputs
        assert unit.solve is not None and unit.build is None
    assert (unit.sweep is not None) == info.has_sweep
    for field, model, default in unit.sections:  # its sections are the config's, with its defaults
        assert RefineConfig.model_fields[field].annotation is model and isinstance(default, model)
        assert REFINE_SECTIONS[field][0] is model


def test_every_method_describes_itself_from_the_config_and_the_reports_facts():
    """A method's sentences are its unit's: a list item (bold name first, one or more sentences) in section
    Methods or the candidates', or a clause of the on-policy sentence; what they quote is the config's."""
    cfg = load_config(SMOKE, ["refine.tau=7", "refine.onpolicy.rho=0.25", "refine.cw_reg.lambda=0.3"])
    about = DescriptionInputs(cfg, prior="the plant's physics with a 10 % mass error.", flight_budget=17)
    texts = {name: unit.describe(about) for name, unit in METHOD_UNITS.items()}
    for name, text in texts.items():
        info = METHOD_UNITS[name].info
        if info.onpolicy and not info.candidate:  # a clause of one sentence
            assert not text.startswith("**") and not text.endswith("."), name
        else:
            assert text.startswith("**") and text.endswith("."), name
        if info.candidate:  # its label, as the report's tables call it
            assert text.startswith(f"**{info.label}**: "), name
    assert "τ = 7 accepted iterations" in texts["u-spc"] and "ρ = 0.25" in texts["r-spc"]
    assert "λ = 0.3," in texts["cw-reg"] and "17 flights" in texts["iter-ls"]
    assert texts["nominal"].endswith("the plant's physics with a 10 % mass error.")
    assert "from θ_TPC," in texts["f-spc"]
    nominal_start = load_config(SMOKE_QUAD, ["refine.start=nominal"])  # a system with a prior
    assert "from θ_nominal (the physics prior)," in METHOD_UNITS["f-spc"].describe(
        DescriptionInputs(nominal_start, "", 0)
    )


@pytest.fixture(scope="module")
def every_method_run(tmp_path_factory):
    """The smoke config's collect, identify and build-scenarios, with every refine method configured."""
    run = tmp_path_factory.mktemp("every-method")
    sets = [arg for item in EVERY_METHOD for arg in ("--set", item)]
    for stage in ("collect", "identify", "build-scenarios"):
        res = CliRunner().invoke(app, [stage, "--config", str(SMOKE), "--workdir", str(run), "-q", *sets])
        assert res.exit_code == 0, res.stderr
    cfg = load_config(SMOKE, EVERY_METHOD)
    return RunContext(config=cfg, config_path=SMOKE, seed=0, workdir=run, quiet=True, overrides=EVERY_METHOD)


@pytest.mark.parametrize("name", [n for n, u in METHOD_UNITS.items() if u.info.refined])
def test_every_refine_method_builds_solves_and_returns_what_the_report_reads(every_method_run, name):
    ctx = every_method_run
    assert name in ctx.config.refine.all_methods
    inputs = method_inputs(ctx, name)
    unit = unit_of(name)
    result = run_method(inputs)
    assert isinstance(result, MethodResult)
    p = ctx.task.model.n_params
    assert result.theta.shape == (p,) and np.all(np.isfinite(result.theta))
    assert (result.controller_cost is not None) == unit.info.learns_weights
    missing = TRACE_COLUMNS - set(result.trace.columns)
    assert not missing, f"{name}: the trace lacks {sorted(missing)}"
    assert {f"theta{k}" for k in range(p)} <= set(result.trace.columns)
    missing = DIAGNOSTICS - set(result.diagnostics)
    assert not missing, f"{name}: the diagnostics lack {sorted(missing)}"
    assert isinstance(result.diagnostics["result_counts"], bool)
    if unit.info.onpolicy:  # its own flights are written beside its model, and counted behind every row
        assert result.batches and result.diagnostics["n_plant_flights"] > ctx.config.n_train
        assert result.trace["flights"].iloc[-1] <= result.diagnostics["n_plant_flights"]


# ---- Method names parse once and round trip; a name's disturbance treatment is its suffix.


def test_method_names_parse_once_and_round_trip():
    import pytest

    from spc_cli.methods import parse_method

    m = parse_method("cw-reg@0.1@lipschitz+preview")
    assert (m.base, m.lam, m.lipschitz, m.disturbance) == ("cw-reg", 0.1, True, "preview")
    assert m.name == "cw-reg@0.1@lipschitz+preview" and m.info.label == "CW-Reg"
    assert parse_method("tpc").name == "tpc" and parse_method("nominal+dob").info.reference
    for bad, why in (
        ("fspc", "unknown model"),
        ("f-spc+warp", "unknown disturbance treatment"),
        ("tpc@lipschitz", "@lipschitz only on a refine method"),
        ("ceiling@lipschitz", "@lipschitz only on a refine method"),
        ("iter-ls@lipschitz", "@lipschitz only on a refine method"),
        ("cw-reg@abc", "a sweep point is cw-reg@<λ>"),
        ("f-spc@0.1", "unknown variant"),
    ):
        with pytest.raises(ValueError, match=why):
            parse_method(bad)


def test_method_names_carry_the_disturbance_treatment():
    assert split_method("f-spc+preview") == ("f-spc", "preview")
    assert split_method("nominal+preview-full") == ("nominal", "preview-full")
    assert split_method("cw-reg@0.1+dob") == ("cw-reg@0.1", "dob")
    assert split_method("tpc") == ("tpc", "none")
    with pytest.raises(ValueError, match=r"\+wind"):
        split_method("tpc+wind")
