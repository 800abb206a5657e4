"""What a report says differently by system comes from the system kind (ReportFacts), and agrees with the task
it describes; every method has its describing sentence in one place (sections/methods.py)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from spc_cli.config import load_config
from spc_cli.methods import METHODS, base_method
from spc_cli.report import ReportContext
from spc_cli.report.sections import METHOD_PROSE
from spc_cli.report.sections.methods import methods_section
from spc_cli.report_facts import LAYOUTS, ReportFacts
from spc_cli.systems import SYSTEM_KINDS, build_task
from tests.support.common import PLUGINS, ROOT, SMOKE

CONFIGS = {
    "linear": SMOKE,
    "quadrotor": ROOT / "configs" / "smoke-quadrotor.yaml",
    "python": PLUGINS / "msd.yaml",
}


def test_every_kind_supplies_its_report_facts():
    assert set(CONFIGS) == set(SYSTEM_KINDS)
    for name, path in CONFIGS.items():
        cfg = load_config(path)
        kind = cfg.system_kind
        facts = kind.report_facts(cfg.system)
        assert kind.name == name and facts.layout in LAYOUTS
        # the headline is V exactly where V is defined, and its reference the ceiling there, else the prior
        assert (facts.headline_metric == "deployment_cost") == kind.deployment_metric, name
        assert facts.gap_reference == ("ceiling" if kind.deployment_metric else "nominal"), name
        assert base_method(facts.summary_reference) in METHODS and set(facts.candidate_rivals) <= set(METHODS)
        assert bool(facts.prior) == cfg.has_prior, name  # the prior in words where there is one
        assert (facts.layout == "tracking") == kind.tracks_reference, name


def test_the_tracking_facts_are_the_tasks():
    cfg = load_config(CONFIGS["quadrotor"])
    facts, task = cfg.system_kind.report_facts(cfg.system), build_task(cfg)
    tracking = facts.tracking
    assert tracking is not None
    assert tracking.state_names == task.state_names and tracking.wind_rows == task.disturbance_rows
    assert tracking.parameter_names == task.model.names
    np.testing.assert_array_equal(np.array(tracking.theta_nominal), task.theta_nominal)
    assert [task.state_names[k] for k in tracking.attitude_rows] == ["roll", "pitch"]
    lags_and_gains = [task.model.names[k] for k in (*tracking.lag_parameters, *tracking.gain_parameters)]
    assert lags_and_gains == ["roll_lag", "pitch_lag", "roll_gain", "pitch_gain"]
    assert tracking.dt_s == cfg.system.dt_s and f"all {len(task.state_names)} rows of W̄" in facts.preview_note
    assert "the prior:" in facts.prior and bool(tracking.prior_mismatch) != cfg.system.prior_is_the_plant


def test_a_layout_has_exactly_its_own_facts():
    with pytest.raises(ValueError, match="layout"):
        ReportFacts(layout="sideways")
    with pytest.raises(ValueError, match="tracking layout needs its TrackingFacts"):
        ReportFacts(layout="tracking")


def test_every_method_has_its_describing_sentence_in_one_place():
    assert set(METHOD_PROSE) == set(METHODS)


def test_the_methods_section_reads_the_system_from_its_facts():
    # the same frames under other facts: the preview's rows, the prior and the model's note are the facts'
    cfg = load_config(CONFIGS["python"])
    with_prior = [*cfg.evaluate.methods, "nominal"]  # the plugin's prior, evaluated
    cfg = cfg.model_copy(update={"evaluate": cfg.evaluate.model_copy(update={"methods": with_prior})})
    per_seed = pd.DataFrame([(0, "tpc", "deployment_cost", 1.0)], columns=["seed", "method", "metric", "value"])
    diag = pd.DataFrame({"seed": [0], "method": [cfg.refine.methods[0]]})
    own = "\n".join(
        methods_section(ReportContext.create(cfg, cfg.system_kind.report_facts(cfg.system), per_seed, diag))
    )
    assert "W̄ in every row (the disturbance enters every state) (a preview" in own
    assert "the physics prior θ_nominal, the plugin's `nominal_theta`." in own
    other = ReportFacts(preview_rows="the rows of a test", prior="a prior of a test.", model_note="A note of a test.")
    text = "\n".join(methods_section(ReportContext.create(cfg, other, per_seed, diag)))
    assert "W̄ in the rows of a test (a preview" in text and "θ_nominal, a prior of a test." in text
    assert text.endswith("A note of a test.\n")
