"""``make mutate``: mutation testing of the numerical core with mutmut, and its summary.

    python -m tests.support.mutation [--modules lq,sysid | all] [--budget-s 3600] [--out reports/mutation]

mutmut (configured in ``pyproject.toml``, ``[tool.mutmut]``) copies the package into ``mutants/``,
makes every small change its operators know (a number, an operator, a name, an argument dropped, an
assignment to None, ...), and runs, for each change, only the tests that call the changed function
(its test selection, recorded in a first run of the suite). A mutant is *killed* when one of them
fails. The run stops at the time budget and resumes where it stopped on the next ``make mutate``
(mutmut keeps its verdicts in ``mutants/``). A file removed from the repo since mutmut copied it into
``mutants/`` is removed there too, and the kills its tests may have made are judged again. The summary,
``reports/mutation/summary.md``, gives the mutants per module, killed and survived, and every survivor with
its one-line reason, read from ``tests/mutation_survivors.yaml`` (a survivor without a reason is listed as
not yet reviewed).

Not part of CI: the whole core takes hours on 2 cores from scratch (a rerun only what a change can affect).
"""

from __future__ import annotations

import argparse
import ast
import difflib
import functools
import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[2]  # this file is tests/support/mutation.py
MUTANTS = ROOT / "mutants"
REASONS = ROOT / "tests" / "mutation_survivors.yaml"

#: the core modules mutmut mutates (the same list as [tool.mutmut] only_mutate), by short name; the systems'
#: plugin loader is not numerics (it imports the user's module and checks it, tested through the CLI)
CORE_MODULES = {
    "lq": "spc_cli/lq.py",
    "kernels": "spc_cli/kernels.py",
    "surrogates": "spc_cli/surrogates.py",
    "sysid": "spc_cli/sysid.py",
    "mpc": "spc_cli/mpc.py",
    "box_qp": "spc_cli/box_qp.py",
    "optim": (
        "spc_cli/optim/box.py",
        "spc_cli/optim/rules.py",
        "spc_cli/optim/projected_gradient.py",
        "spc_cli/optim/results.py",
        "spc_cli/optim/rounds.py",
        "spc_cli/optim/constrained.py",
    ),
    "theory": "spc_cli/theory.py",
    "metrics": "spc_cli/metrics.py",
    "diffctrl": "spc_cli/diffctrl.py",
    "systems": (
        "spc_cli/systems/base.py",
        "spc_cli/systems/linear.py",
        "spc_cli/systems/quadrotor.py",
        "spc_cli/systems/references.py",
    ),
    "aggregation": "spc_cli/report/aggregation.py",
}

#: mutmut's exit codes, read as verdicts: a timeout, a crash or a type-check failure detects the mutant too
#: mutmut's record of every test's duration, in the folder its tests run in (``mutants/``)
STATS = "mutmut-stats.json"
#: set to the mutant's name while mutmut runs a mutant's tests
MUTANT_UNDER_TEST = "MUTANT_UNDER_TEST"

KILLED = {1, 3, 36, 24, -24, 152, 255, -11, -9, 37}
SURVIVED = {0}
NO_TESTS = {5, 33}


class MutateError(Exception):
    """Bad input to make mutate: one line, exit 2."""


def _paths(name: str) -> tuple[str, ...]:
    path = CORE_MODULES[name]
    return path if isinstance(path, tuple) else (path,)


def _module_prefix(path: str) -> str:
    """``spc_cli/lq.py`` -> ``spc_cli.lq.`` (the prefix of its mutants' names)."""
    return path.removesuffix(".py").replace("/", ".") + "."


def parse_modules(text: str) -> list[str]:
    """The short names of ``--modules`` ("all" or a comma list), each one a core module, in the core's order."""
    if text.strip() == "all":
        return list(CORE_MODULES)
    names = [name.strip() for name in text.split(",") if name.strip()]
    unknown = [name for name in names if name not in CORE_MODULES]
    if unknown or not names:
        raise MutateError(
            f"make mutate: no core module {', '.join(map(repr, unknown)) or repr(text)}; "
            f"MODULES is 'all' or a comma list of {', '.join(CORE_MODULES)}"
        )
    return [name for name in CORE_MODULES if name in names]


def require_clean_tree(root: Path = ROOT) -> str:
    """The commit the summary describes; a tree with uncommitted changes to tracked files is refused."""
    status = subprocess.run(
        ["git", "status", "--porcelain", "--untracked-files=no"], cwd=root, capture_output=True, text=True
    )
    if status.returncode != 0:
        raise MutateError(f"make mutate: not a git work tree ({status.stderr.strip()})")
    changed = [line[3:] for line in status.stdout.splitlines()]
    if changed:
        raise MutateError(
            f"make mutate: the tree has uncommitted changes ({', '.join(changed[:3])}"
            f"{', …' if len(changed) > 3 else ''}); commit or stash them, so the summary names one commit"
        )
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True)
    return head.stdout.strip()


def _sources(modules: list[str]) -> set[str]:
    """The source paths of the modules."""
    return {path for name in modules for path in _paths(name)}


def unjudged_in(modules: list[str], verdicts: dict[str, tuple[str, int | None]]) -> list[str]:
    """The names of the modules' mutants that mutmut has no verdict for yet (in its order)."""
    wanted = _sources(modules)
    return [name for name, (source, code) in verdicts.items() if source in wanted and code is None]


def fastest_first(items: list, durations: dict[str, float]) -> list:
    """A mutant's tests in the order that reaches a failing one soonest: mutmut hands pytest the tests that call the
    mutated function as a set, in no order, and stops at the first failure, so a mutant killed by a 0.3 s test may
    first pay for a 40 s pipeline test. Module by module (a module's fixtures are made once), the modules by the
    mean duration of their tests, each module's tests by their own duration; a test mutmut has no duration for
    last. ``items``: pytest's items (anything with a ``nodeid``); ``durations``: seconds by node id."""
    unknown = max(durations.values(), default=0.0) + 1.0
    cost = {item.nodeid: durations.get(item.nodeid, unknown) for item in items}
    modules: dict[str, list] = {}
    for item in items:
        modules.setdefault(item.nodeid.split("::", 1)[0], []).append(item)
    mean = {name: sum(cost[i.nodeid] for i in group) / len(group) for name, group in modules.items()}
    return [
        item for name in sorted(modules, key=mean.get) for item in sorted(modules[name], key=lambda i: cost[i.nodeid])
    ]


def order_for_mutant(items: list) -> list:
    """``items`` by :func:`fastest_first` while mutmut runs a mutant's tests (in ``mutants/``, where it records the
    durations), else as they are."""
    if not os.environ.get(MUTANT_UNDER_TEST) or not Path(STATS).is_file():
        return items
    return fastest_first(items, _recorded_durations(Path(STATS).resolve()))


@functools.cache
def _recorded_durations(path: Path) -> dict[str, float]:
    return json.loads(path.read_text()).get("duration_by_test", {})


def _mutmut(arguments: list[str], children: int, budget_s: float) -> bool:
    """One ``mutmut run``; whether the budget stopped it."""
    command = [str(Path(sys.executable).parent / "mutmut"), "run", "--max-children", str(children), *arguments]
    with subprocess.Popen(command, cwd=ROOT, start_new_session=True) as proc:
        try:
            proc.wait(timeout=budget_s)
            return False
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait()
            return True


#: the folders mutmut copies into ``mutants/`` beside the mutated source (its default ``tests/`` and ``also_copy``
#: of ``[tool.mutmut]``): it copies them over what is there and deletes nothing, so a file removed from the repo (a
#: test file merged into another) stays in ``mutants/`` and goes on running among a mutant's tests
COPIED_FOLDERS = ("tests", "configs", "pipelines", "reports", "docs")


def prune_copies(root: Path = ROOT, mutants: Path = MUTANTS) -> list[str]:
    """Delete the files of ``mutants/``'s copied folders that the repo no longer has; their paths, relative."""
    removed = []
    for folder in COPIED_FOLDERS:
        for path in sorted((mutants / folder).rglob("*")):
            relative = path.relative_to(mutants)
            if path.is_file() and "__pycache__" not in relative.parts and not (root / relative).exists():
                path.unlink()
                removed.append(relative.as_posix())
    return removed


def _function_of(mutant: str) -> str:
    """The function a mutant's name belongs to, as mutmut's test records name it."""
    return mutant.replace("__init__.", "").rsplit("__mutmut_", 1)[0]


def forget_kills_by(files: list[str], mutants: Path = MUTANTS) -> int:
    """Forget every kill a test in one of ``files`` (paths relative to the repo) may have made, and those tests.

    mutmut does not record which test killed a mutant: every killed mutant whose function's tests include one of
    them goes back to no verdict (the next run judges it again, by the tests there are), and the tests leave
    mutmut's records (which tests call each function, their durations). A survivor stays one: fewer tests kill no
    more. Returns how many verdicts were dropped.
    """
    stats_path = mutants / STATS
    gone = set(files)
    if not gone or not stats_path.is_file():
        return 0
    stats = json.loads(stats_path.read_text())

    def removed(test: str) -> bool:
        return test.split("::", 1)[0] in gone

    by_function = stats.get("tests_by_mangled_function_name", {})
    touched = {function for function, tests in by_function.items() if any(map(removed, tests))}
    dropped = 0
    for meta in sorted(mutants.glob("spc_cli/**/*.py.meta")):
        record = json.loads(meta.read_text())
        codes = record["exit_code_by_key"]
        mine = [name for name, code in codes.items() if code in KILLED and _function_of(name) in touched]
        for name in mine:
            codes[name] = None
        if mine:
            meta.write_text(json.dumps(record))
            dropped += len(mine)
    stats["tests_by_mangled_function_name"] = {
        function: [test for test in tests if not removed(test)] for function, tests in by_function.items()
    }
    stats["duration_by_test"] = {t: d for t, d in stats.get("duration_by_test", {}).items() if not removed(t)}
    stats_path.write_text(json.dumps(stats))
    return dropped


def run_mutmut(modules: list[str], budget_s: float, children: int) -> tuple[float, bool]:
    """``mutmut run`` on the modules' mutants until done or the budget; (seconds, whether the budget stopped it).

    The whole core: no names, so mutmut keeps the verdicts of functions unchanged since its last run. A subset
    resumes as well: mutmut reruns every mutant it is given by name, so it is given the subset's mutants that have no
    verdict yet (every mutant of the subset on a first run); verdicts mutmut drops on the way (a test file or a
    function changed since its last run) are run in a second pass."""
    started = time.monotonic()
    if modules == list(CORE_MODULES):
        return time.monotonic() - started, _mutmut([], children, budget_s)
    verdicts, subset = read_verdicts(), _sources(modules)
    known = any(source in subset for source, _ in verdicts.values())
    names = unjudged_in(modules, verdicts) if known else [_module_prefix(path) + "*" for path in subset]
    for _ in range(2):  # the second pass: verdicts dropped during the first
        if not names:
            return time.monotonic() - started, False
        left = budget_s - (time.monotonic() - started)
        if left <= 0 or _mutmut(names, children, left):
            return time.monotonic() - started, True
        names = unjudged_in(modules, read_verdicts())
    return time.monotonic() - started, bool(names)


def read_verdicts() -> dict[str, tuple[str, int | None]]:
    """Every mutant mutmut knows: name -> (its module's source path, exit code or None if not yet run)."""
    verdicts = {}
    for meta in sorted(MUTANTS.glob("spc_cli/**/*.py.meta")):
        source = str(meta.relative_to(MUTANTS)).removesuffix(".meta")
        for name, code in json.loads(meta.read_text())["exit_code_by_key"].items():
            verdicts[name] = (source, code)
    return verdicts


def module_of(source: str) -> str | None:
    """The short core name of a source path (systems/* is one module), or None outside the selection."""
    for name in CORE_MODULES:
        if source in _paths(name):
            return name
    return None


class MutantSources:
    """The changed lines of each mutant, read from mutmut's generated files (every mutant is a function there)."""

    def __init__(self, root: Path = MUTANTS) -> None:
        self.root = root
        self._functions: dict[str, dict[str, str]] = {}

    def _of(self, source: str) -> dict[str, str]:
        if source not in self._functions:
            path = self.root / source
            text = path.read_text() if path.exists() else ""
            tree = ast.parse(text) if text else ast.Module(body=[], type_ignores=[])
            lines = text.splitlines()  # one split: get_source_segment would split the (large) file per function
            self._functions[source] = {
                node.name: "\n".join(lines[node.lineno - 1 : node.end_lineno])
                for node in ast.walk(tree)
                if isinstance(node, ast.FunctionDef) and "__mutmut_" in node.name
            }
        return self._functions[source]

    def diff(self, name: str, source: str) -> str:
        """``- old / + new`` of the mutant against its original (the first differing lines)."""
        local = name.rsplit(".", 1)[-1]
        functions = self._of(source)
        original = functions.get(local.rsplit("__mutmut_", 1)[0] + "__mutmut_orig", "")
        mutant = functions.get(local, "")
        body = difflib.ndiff(original.splitlines()[1:], mutant.splitlines()[1:])
        changed = [f"{line[0]} {line[2:].strip()}" for line in body if line[:1] in "+-"]
        return " / ".join(changed[:4]) or "(no textual change found)"


def summary(verdicts, modules: list[str], commit: str, seconds: float, stopped: bool, reasons: dict) -> str:
    """reports/mutation/summary.md: counts per module, the kill rate, and each survivor with its reason."""
    counts: dict[str, Counter] = {name: Counter() for name in modules}
    survivors = []
    for mutant, (source, code) in verdicts.items():
        module = module_of(source)
        if module not in counts:
            continue
        verdict = (
            "killed"
            if code in KILLED
            else "survived"
            if code in SURVIVED
            else "no tests"
            if code in NO_TESTS
            else "not run"
            if code is None
            else "other"
        )
        counts[module][verdict] += 1
        if verdict in ("survived", "no tests"):
            survivors.append((module, mutant, verdict))
    total = sum(counts.values(), Counter())
    judged = total["killed"] + total["survived"] + total["no tests"]
    rate = total["killed"] / judged if judged else float("nan")
    lines = [
        "# Mutation testing of the numerical core",
        "",
        f"mutmut 3 at commit `{commit}`, `make mutate` (`python -m tests.support.mutation`): {judged} mutants judged in "
        f"{seconds / 60:.0f} min on 2 cores"
        + (
            f"; **{total['not run']} not run yet** (the run was stopped before the end: `make mutate` resumes it). "
            if total["not run"] or stopped
            else ". "
        )
        + "A mutant is one small change to the code (a number, an operator, a name, a dropped argument, an assignment "
        "to None); it is killed when a test that calls the changed function fails. String mutations are off (in "
        "the core they are error messages and labels). Functions compiled by numba (`@njit`) are not mutated: mutmut "
        "does not mutate decorated functions; the compiled kernels are held to NumPy references instead "
        "(`tests/support/reference_implementations.py`). The tests are `make test`'s without the structural ones (imports, "
        "README, subprocess runs, signals, the dask cluster) and without those marked `end_to_end` (every stage of "
        "a config through the CLI, up to 30 s each, which every surviving mutant would pay for): the kill rate is a "
        "lower bound on what `make test` catches.",
        "",
        f"**Kill rate: {rate:.1%}** ({total['killed']} killed of {judged}; a mutant no selected test reaches counts "
        "as survived).",
        "",
        "| module | mutants | killed | survived | no test reaches it | not run yet | kill rate |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in modules:
        c = counts[name]
        n = c["killed"] + c["survived"] + c["no tests"]
        lines.append(
            f"| `{name}` | {sum(c.values())} | {c['killed']} | {c['survived']} | {c['no tests']} | {c['not run']} | "
            f"{c['killed'] / n:.1%} |"
            if n
            else f"| `{name}` | {sum(c.values())} | 0 | 0 | 0 | {c['not run']} | n/a |"
        )
    lines += ["", "## Survivors", ""]
    if not survivors:
        lines.append("None.")
    sources = MutantSources()
    heading = None
    for module, mutant, verdict in sorted(survivors):
        if module != heading:
            heading = module
            lines += ["", f"### `{module}`", ""]
        reason = reasons.get(mutant, "not yet reviewed")
        diff = sources.diff(mutant, verdicts[mutant][0]).replace("`", "'")
        lines.append(f"- `{mutant}` ({verdict}): `{diff}`. {reason}")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="make mutate", description=__doc__.splitlines()[0])
    parser.add_argument("--modules", default="all", help="'all' or a comma list of: " + ", ".join(CORE_MODULES))
    parser.add_argument("--budget-s", type=float, default=3600.0, help="stop mutmut after this many seconds")
    parser.add_argument("--children", type=int, default=2, help="mutants tested at once")
    parser.add_argument("--out", type=Path, default=ROOT / "reports" / "mutation")
    parser.add_argument("--summary-only", action="store_true", help="write the summary from mutmut's last verdicts")
    args = parser.parse_args(argv)
    try:
        modules = parse_modules(args.modules)
        if args.budget_s <= 0:
            raise MutateError(f"make mutate: BUDGET_S must be positive, not {args.budget_s:g}")
        commit = require_clean_tree()
    except MutateError as exc:
        print(exc, file=sys.stderr)
        return 2
    log = MUTANTS / "make-mutate.json"  # the run time over resumed runs, kept beside mutmut's verdicts
    spent = json.loads(log.read_text()) if log.exists() else {"seconds": 0.0, "stopped": False}
    if not args.summary_only:
        removed = prune_copies()
        if removed:
            dropped = forget_kills_by([path for path in removed if path.endswith(".py")])
            print(
                f"make mutate: {len(removed)} files gone from the repo removed from mutants/ "
                f"({', '.join(removed[:3])}{', …' if len(removed) > 3 else ''}); {dropped} kills their tests may "
                "have made are judged again"
            )
        seconds, stopped = run_mutmut(modules, args.budget_s, args.children)
        spent = {"seconds": spent["seconds"] + seconds, "stopped": stopped}
        log.write_text(json.dumps(spent))
    seconds, stopped = spent["seconds"], spent["stopped"]
    reasons = (yaml.safe_load(REASONS.read_text()) or {}) if REASONS.exists() else {}
    text = summary(read_verdicts(), modules, commit, seconds, stopped, reasons)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "summary.md").write_text(text)
    print(text.split("\n\n")[2])
    return 0


if __name__ == "__main__":
    sys.exit(main())
