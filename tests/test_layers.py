"""The package's layers, from its imports (module level and inside functions): core below systems below
config below stages below the CLI, and no cycles."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "spc_cli"
#: the numerical core: pure computation, no knowledge of system kinds, configs, stages or the CLI
CORE = {
    "lq",
    "kernels",
    "box_qp",
    "mpc",
    "surrogates",
    "sysid",
    "refine",
    "theory",
    "metrics",
    "diffctrl",
    "model",
    "reference_propagation",
}
#: below everything: errors and the artifact I/O helpers
BASE = {"errors"}


def _node(module: str) -> str:
    """A module's node in the layer graph: a package's modules are one node (``systems``, ``stages``)."""
    return module.split(".")[0]


def imports() -> dict[str, set[str]]:
    """{module node: the package nodes it imports}, relative and absolute imports, at any depth of the file."""
    graph: dict[str, set[str]] = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE).with_suffix("").parts
        module = ".".join(parts[:-1] if parts[-1] == "__init__" else parts) or "__init__"
        package = list(parts[:-1])
        targets = graph.setdefault(_node(module), set())
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package[: len(package) - (node.level - 1)]
                    name = ".".join([*base, *([node.module] if node.module else [])])
                    names = [name] if node.module else [f"{'.'.join(base)}.{a.name}".strip(".") for a in node.names]
                elif (node.module or "").startswith("spc_cli"):
                    names = [node.module.removeprefix("spc_cli").lstrip(".")]
                else:
                    continue
                targets.update(_node(n) for n in names if n)
            elif isinstance(node, ast.Import):
                targets.update(
                    _node(a.name.removeprefix("spc_cli.")) for a in node.names if a.name.startswith("spc_cli.")
                )
        targets.discard(_node(module))
    return graph


def test_the_core_imports_no_system_config_stage_or_cli():
    graph = imports()
    for module in CORE:
        assert module in graph, f"{module}: listed as core but not found"
        wrong = graph[module] & {"systems", "config", "stages", "cli", "api", "report", "bench"}
        assert not wrong, f"spc_cli.{module} (core) imports {sorted(wrong)}"
        assert graph[module] <= CORE | BASE, (module, graph[module] - CORE - BASE)


def test_systems_import_no_stage_config_or_cli():
    wrong = imports()["systems"] & {"stages", "config", "cli", "api", "report"}
    assert not wrong, f"spc_cli.systems imports {sorted(wrong)}"


def test_the_layer_graph_has_no_cycle():
    graph = imports()
    state: dict[str, str] = {}

    def visit(node: str, trail: list[str]) -> None:
        state[node] = "open"
        for nxt in sorted(graph.get(node, ())):
            assert state.get(nxt) != "open", "import cycle: " + " -> ".join([*trail, node, nxt])
            if nxt not in state:
                visit(nxt, [*trail, node])
        state[node] = "done"

    for node in sorted(graph):
        if node not in state:
            visit(node, [])


def test_the_layer_check_sees_an_upward_import(tmp_path, monkeypatch):
    # the check itself: a core module that imports config must be caught
    fake = tmp_path / "spc_cli"
    fake.mkdir()
    (fake / "lq.py").write_text("def f():\n    from .config import load_config\n")
    (fake / "config.py").write_text("from .lq import f\n")
    monkeypatch.setattr(__import__(__name__, fromlist=["PACKAGE"]), "PACKAGE", fake)
    graph = imports()
    assert graph["lq"] == {"config"} and graph["config"] == {"lq"}


def test_every_module_lists_exactly_its_public_names_in___all__():
    import importlib

    for path in sorted(PACKAGE.rglob("*.py")):
        parts = ("spc_cli", *path.relative_to(PACKAGE).with_suffix("").parts)
        if parts[-1] == "__main__":
            continue
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        module = importlib.import_module(name)
        tree = ast.parse(path.read_text())
        public = {
            n.name for n in tree.body if isinstance(n, ast.FunctionDef | ast.ClassDef) and not n.name.startswith("_")
        }
        listed = getattr(module, "__all__", None)
        assert listed is not None or not public, f"{name}: no __all__ (public: {sorted(public)})"
        missing = [n for n in listed or () if not hasattr(module, n)]
        assert not missing, f"{name}.__all__ names {missing}, which the module does not define"
        unlisted = sorted(public - set(listed or ()))
        assert not unlisted, f"{name}: public {unlisted} not in __all__"


def test_no_function_is_longer_than_100_lines():
    long = []
    for path in sorted(PACKAGE.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                length = node.end_lineno - node.lineno + 1
                if length > 100:
                    long.append(f"{path.relative_to(PACKAGE)}:{node.name} ({length} lines)")
    assert not long, "split by what they do: " + ", ".join(long)


def test_every_refine_method_with_a_step_rule_has_exactly_one_setup():
    from spc_cli.methods import METHODS
    from spc_cli.stages.refine import METHOD_SETUPS

    with_step_rule = {m for m, info in METHODS.items() if info.refined and info.step_rule}
    assert set(METHOD_SETUPS) == with_step_rule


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


def test_the_report_builders_are_pure():
    # the report package builds text and figures; only the report stage reads artifacts and writes files
    wrong = imports()["report"] & {"stages", "cli", "api", "artifacts"}
    assert not wrong, f"spc_cli.report imports {sorted(wrong)}"
    for path in (PACKAGE / "report").glob("*.py"):
        calls = {
            node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", "")
            for node in ast.walk(ast.parse(path.read_text()))
            if isinstance(node, ast.Call)
        }
        assert not calls & {"open", "savefig", "write_text", "write_bytes", "read_text", "to_csv", "mkdir"}, path
