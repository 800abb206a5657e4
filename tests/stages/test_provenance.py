"""Each stage depends only on what it reads (spc_cli/stages/provenance.py): every stage runs with every config field
it does not declare made unreadable; a refine setting reruns refine and evaluate only; a data setting makes every
stage stale, and the message names the field and the earliest stage it changes."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from spc_cli.cli import app
from spc_cli.config import load_config
from spc_cli.stages import build_scenarios, collect, evaluate, identify, refine
from spc_cli.stages.common import RunContext
from spc_cli.stages.provenance import ADDED_SINCE_RECORDED, STAGES, changed_fields, read_values, stage_reads
from tests.support.common import PLUGINS, SMOKE, SMOKE_QUAD

runner = CliRunner()
STAGE_MODULES = dict(zip(STAGES, (collect, identify, build_scenarios, refine, evaluate), strict=True))
#: the rounding probe's worker gets a pickled config; the fields it reads are the stage's own
NO_PROBE = ("refine.rounding_probe=false",)


class Unreadable:
    """A config field a stage must not read: any use of it raises."""

    def __init__(self, field: str) -> None:
        object.__setattr__(self, "field", field)

    def _refuse(self, *_args):
        raise LookupError(f"read {object.__getattribute__(self, 'field')}, which the stage does not declare")

    __getattr__ = __getitem__ = __eq__ = __iter__ = __bool__ = __len__ = __float__ = __int__ = __index__ = _refuse
    __hash__ = None  # type: ignore[assignment]


def _without(cfg, field: str):
    """The config with ``field`` (a section, or ``section.field``) made unreadable."""
    top, _, sub = field.partition(".")
    section = Unreadable(field) if not sub else getattr(cfg, top).model_copy(update={sub: Unreadable(field)})
    return cfg.model_copy(update={top: section})


def _undeclared(cfg, stage: str) -> list[str]:
    """Every top-level section and section field the stage does not declare (labels aside: experiment, description)."""
    declared = stage_reads(stage)
    fields = []
    for top in ("system", "data", "cost", "refine", "evaluate", "report"):
        if top in declared:
            continue
        subs = [f"{top}.{f}" for f in type(getattr(cfg, top)).model_fields]
        if any(d.startswith(f"{top}.") for d in declared):
            fields += [f for f in subs if f not in declared]
        else:
            fields.append(top)
    return fields


@pytest.mark.parametrize("config", [SMOKE, SMOKE_QUAD, PLUGINS / "msd.yaml"], ids=["linear", "quadrotor", "plugin"])
def test_each_stage_reads_only_the_config_fields_it_declares(tmp_path, config):
    cfg = load_config(config, NO_PROBE)
    made = RunContext.create(cfg, config, 0, tmp_path, quiet=True, overrides=NO_PROBE)
    for stage in STAGES:
        STAGE_MODULES[stage].run(made)
    for stage in STAGES:
        fields = _undeclared(cfg, stage)
        assert fields, stage
        for field in fields:
            ctx = RunContext.create(cfg, config, 0, tmp_path, quiet=True, force=True, overrides=NO_PROBE)
            for each in STAGES:  # what the manifests record (the declared fields) is read before the stage runs
                ctx.stage_hash(each)
            ctx.config = _without(cfg, field)
            STAGE_MODULES[stage].run(ctx)


def test_a_field_a_stage_reads_is_caught_when_it_is_not_declared(tmp_path):
    """The check above can fail: collect reads data, and made unreadable it stops at once."""
    cfg = load_config(SMOKE)
    ctx = RunContext.create(cfg, SMOKE, 0, tmp_path, quiet=True)
    ctx.config = _without(cfg, "data")
    with pytest.raises(LookupError, match="read data, which the stage does not declare"):
        collect.run(ctx)


#: a quick run of the smoke config: two refine methods, three controllers
QUICK = ("refine.methods=[f-spc,iter-ls]", "evaluate.methods=[tpc,f-spc,iter-ls]", "report.seeds=[0]")


def _run(workdir, *sets: str, command: str = "run"):
    args = [command, "--config", str(SMOKE), "--seed", "0", "--workdir", str(workdir), "-q"]
    if command == "run":
        args += ["--out", str(workdir.parent / "report"), "--no-figures"]
    return runner.invoke(app, [*args, *(a for item in (*QUICK, *sets) for a in ("--set", item))])


def _manifests(workdir) -> dict[str, bytes]:
    return {str(p.relative_to(workdir)): p.read_bytes() for p in sorted(workdir.rglob("manifest.json"))}


@pytest.mark.end_to_end
def test_a_refine_setting_reruns_refine_and_evaluate_only(tmp_path):
    run = tmp_path / "run"
    assert _run(run).exit_code == 0
    before = _manifests(run)
    res = _run(run, "refine.tau=3")
    assert res.exit_code == 0, res.stderr
    after = _manifests(run)
    assert set(after) == set(before)
    for name in before:
        upstream = name.split("/")[0] in ("collect", "identify", "scenarios")
        assert (after[name] == before[name]) == upstream, name
    assert json.loads(after["refine/f-spc/manifest.json"])["reads"]["refine"]["tau"] == 3
    assert "refine" not in json.loads(after["collect/manifest.json"])["reads"]


@pytest.mark.end_to_end
def test_a_data_setting_makes_every_stage_stale_and_names_the_field_and_the_earliest_stage(tmp_path):
    run = tmp_path / "run"
    assert _run(run).exit_code == 0
    before = _manifests(run)
    stale = _run(run, "data.n_trajectories=11", command="refine")
    assert stale.exit_code == 2 and stale.stderr.count("\n") == 1, stale.stderr
    assert (
        "(data.n_trajectories: 10 -> 11); the earliest stage they change is collect: rerun `spc collect" in stale.stderr
    )
    assert _manifests(run) == before  # refused: nothing written
    assert _run(run, "data.n_trajectories=11").exit_code == 0
    after = _manifests(run)
    assert all(after[name] != before[name] for name in before)


def test_changed_fields_name_each_leaf_that_differs():
    recorded = {"data": {"n_trajectories": 10, "policy": {"excitation_std": 0.5}}, "cost": {"Q": [1, 2]}}
    current = {"data": {"n_trajectories": 10, "policy": {"excitation_std": 0.7}}, "cost": {"Q": [1, 3]}}
    assert changed_fields(recorded, current) == ["data.policy.excitation_std: 0.5 -> 0.7", "cost.Q: [1, 2] -> [1, 3]"]
    assert changed_fields({"refine": {"tau": 5}}, {"refine": {"tau": 5, "rho": 1.0}}) == ["refine.rho: (none) -> 1.0"]
    assert changed_fields(current, current) == []


@pytest.mark.end_to_end
def test_a_run_with_a_set_item_has_its_own_folder_and_reuses_the_stages_it_shares(tmp_path):
    """`spc run --set refine.tau=3` never replaces the config's own run: it goes to <experiment>/<item>/seed-0,
    and copies collect, identify and build-scenarios from the run that made them from the same fields and inputs."""
    quick = [a for item in QUICK for a in ("--set", item)]
    args = ["run", "--config", str(SMOKE), "--seeds", "0", "--data-root", str(tmp_path), "-q", "--no-figures", *quick]
    assert runner.invoke(app, args).exit_code == 0
    plain = next(p for p in (tmp_path / "smoke").iterdir() if p.name.startswith("refine.methods"))
    before = _manifests(plain / "seed-0")
    res = runner.invoke(app, [*args, "--set", "refine.tau=3"])
    assert res.exit_code == 0, res.stderr
    assert _manifests(plain / "seed-0") == before  # the run without the item is untouched
    own = plain.with_name(plain.name + ",refine.tau=3") / "seed-0"
    for stage, artifact in (
        ("collect", "trajectories.parquet"),
        ("identify", "model.npz"),
        ("scenarios", "scenarios.npz"),
    ):
        manifest = json.loads((own / stage / "manifest.json").read_text())
        assert manifest["reused_from"] == str(plain / "seed-0" / stage)
        assert manifest["overrides"][-1] == "refine.tau=3"
        assert (own / stage / artifact).read_bytes() == (plain / "seed-0" / stage / artifact).read_bytes()
    refined = json.loads((own / "refine" / "f-spc" / "manifest.json").read_text())
    assert "reused_from" not in refined and refined["reads"]["refine"]["tau"] == 3
    assert (own.parent / "report" / "results.md").is_file()


@pytest.mark.end_to_end
def test_a_sweep_over_a_refine_setting_collects_once_per_seed(tmp_path):
    """3 values of refine.tau × 2 seeds: 6 tasks, and collect (identify, build-scenarios) runs once per seed."""
    raw = SMOKE.read_text()
    config = tmp_path / "quick.yaml"
    cfg = load_config(SMOKE, QUICK)
    import yaml

    quick = yaml.safe_load(raw)
    quick["refine"]["methods"], quick["evaluate"]["methods"] = cfg.refine.methods, cfg.evaluate.methods
    config.write_text(yaml.safe_dump(quick))
    res = runner.invoke(
        app,
        ["sweep", "--config", str(config), "--seeds", "0,1", "--set", "refine.tau=3,4,5", "--data-root", str(tmp_path)],
    )
    assert res.exit_code == 0, res.stderr
    made = {}
    for path in (tmp_path / "smoke" / "sweep").rglob("manifest.json"):
        manifest = json.loads(path.read_text())
        if "reused_from" not in manifest:
            made.setdefault((manifest["stage"], manifest["seed"]), []).append(path)
    for stage in ("collect", "identify", "build-scenarios"):
        assert [len(made[(stage, seed)]) for seed in (0, 1)] == [1, 1], stage
    assert [len(made[("refine", seed)]) for seed in (0, 1)] == [3 * len(cfg.refine.all_methods)] * 2


def _quick_config(tmp_path):
    import yaml

    cfg = load_config(SMOKE, QUICK)
    quick = yaml.safe_load(SMOKE.read_text())
    quick["refine"]["methods"], quick["evaluate"]["methods"] = cfg.refine.methods, cfg.evaluate.methods
    config = tmp_path / "quick.yaml"
    config.write_text(yaml.safe_dump(quick))
    return config


def _sweep(config, root, *extra: str):
    args = ["sweep", "--config", str(config), "--seeds", "0,1", "--set", "refine.tau=3,4", "--data-root", str(root)]
    return runner.invoke(app, [*args, *extra])


def _files(root) -> dict[str, object]:
    """Every file of a sweep's tasks: its bytes; a JSON file (a manifest, metrics.json) without the times it
    measured (``*time_s``, which no two runs share) and with its root spelled <root>."""
    out: dict[str, object] = {}
    for path in sorted((root / "smoke" / "sweep").rglob("*")):
        if not path.is_file() or path.parent.name == "sweep":
            continue
        name = str(path.relative_to(root))
        if path.suffix == ".json":
            values = json.loads(path.read_text().replace(str(root), "<root>"))
            if "outputs" in values:  # a JSON output's hash covers its times
                values["outputs"] = {k: v for k, v in values["outputs"].items() if not k.endswith(".json")}
            out[name] = {k: v for k, v in values.items() if not k.endswith("time_s")}
        else:
            out[name] = path.read_bytes()
    return out


@pytest.mark.end_to_end
def test_a_sweep_without_a_shared_disk_writes_what_one_with_a_shared_disk_writes(tmp_path):
    """Workers that compute in private scratch folders and send their files back (through the scheduler, or a
    store) leave the same artifacts and manifests as workers writing into the data root; the tasks of a seed still
    share its data; a resubmitted sweep skips the tasks already complete."""
    config = _quick_config(tmp_path)
    res = _sweep(config, tmp_path / "shared")
    assert res.exit_code == 0, res.stderr
    res = _sweep(config, tmp_path / "sent", "--no-shared-disk")
    assert res.exit_code == 0, res.stderr
    stored = _sweep(config, tmp_path / "stored", "--store", (tmp_path / "store").as_uri())
    assert stored.exit_code == 0, stored.stderr
    shared = _files(tmp_path / "shared")
    assert len(shared) > 20 and _files(tmp_path / "sent") == shared and _files(tmp_path / "stored") == shared
    reused = [name for name, m in shared.items() if name.endswith("collect/manifest.json") and "reused_from" in m]
    assert len(reused) == 2  # the second task of each seed
    again = _sweep(config, tmp_path / "sent", "--no-shared-disk")
    assert again.exit_code == 0 and again.stderr.count("already complete") == 4, again.stderr
    assert _files(tmp_path / "sent") == shared


@pytest.mark.parametrize(
    ("extra", "pattern"),
    [
        (("--store", "nosuch://bucket/x"), "--store nosuch://bucket/x: "),
        (("--set", "report.seeds=[0],[1]"), "--set report.seeds: no stage of a sweep's task reads it"),
        (("--scheduler", "tcp://127.0.0.1:9"), "--scheduler tcp://127.0.0.1:9: no Dask scheduler answered within 1 s"),
    ],
)
def test_a_bad_sweep_option_is_one_line_and_writes_nothing(tmp_path, monkeypatch, extra, pattern):
    import spc_cli.stages.sweep as sweep

    monkeypatch.setattr(sweep, "SCHEDULER_TIMEOUT_S", 1)
    args = ["sweep", "--config", str(SMOKE), "--seeds", "0", "--data-root", str(tmp_path / "d"), *extra]
    res = runner.invoke(app, args)
    assert res.exit_code == 2 and res.stderr.count("\n") == 1 and pattern in res.stderr, res.stderr
    assert not (tmp_path / "d").exists()


def test_a_setting_added_since_runs_recorded_their_reads_is_left_out_of_the_record_at_its_old_value():
    plain = load_config(SMOKE)
    dumped = plain.model_dump(mode="json")
    for added, old_value in ADDED_SINCE_RECORDED.items():
        section, leaf = added.rsplit(".", 1)
        node = dumped
        for part in section.split("."):
            node = node[part]
        assert node[leaf] == old_value, added  # a real setting, whose default is the old runs' value
        recorded = read_values(plain, (section,))[section]
        assert leaf not in recorded  # a run made before the setting existed recorded the same
        other = 5 if isinstance(old_value, int) else None
        changed = read_values(load_config(SMOKE, [f"{added}={other}"]), (section,))[section]
        assert changed[leaf] == other and {k: v for k, v in changed.items() if k != leaf} == recorded
