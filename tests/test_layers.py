"""The package's layers, from its imports (module level and inside functions): core below systems below
config below stages below the CLI, and no cycles; and the tests' own layout: no test module imports another.

It stays at the top of tests/: it holds the structure of every layer of the package at once (and of tests/),
not one unit that a subfolder mirrors."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "spc_cli"
TESTS = Path(__file__).resolve().parent


#: the numerical core: pure computation, no knowledge of system kinds, configs, stages or the CLI
CORE = {
    "lq",
    "kernels",
    "box_qp",
    "mpc",
    "surrogates",
    "sysid",
    "optim",
    "theory",
    "metrics",
    "diffctrl",
    "model",
    "reference_propagation",
}


#: below everything: the typed errors, and the config schema's shared base and error format (no I/O, no numerics)
BASE = {"errors", "schema"}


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


def test_the_optimizer_imports_no_method_system_or_stage():
    wrong = imports()["optim"] & {"methods", "systems", "stages", "config", "cli", "api", "report"}
    assert not wrong, f"spc_cli.optim imports {sorted(wrong)}"


def test_methods_import_no_stage_config_or_cli():
    wrong = imports()["methods"] & {"stages", "config", "cli", "api", "report"}
    assert not wrong, f"spc_cli.methods imports {sorted(wrong)}"


#: config fields whose vocabulary shares words with method names (``refine.start: nominal``, ``box.center: tpc``):
#: a comparison with one of these is about the field's value, not about a method
_FIELD_VOCABULARY = {"center", "start"}


def method_name_tests(package: Path) -> list[str]:
    """Every comparison of a value with a method's name (``== "diffctrl"``, ``in ("tpc", ...)``, ``!=``) outside
    ``methods/``, as ``file:line``: what a method is and needs is asked of the method, never read off its name."""
    from spc_cli.methods import METHODS

    names = set(METHODS)
    found = []
    for path in sorted(package.rglob("*.py")):
        if path.relative_to(package).parts[0] == "methods":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.Compare):
                continue
            sides = [node.left, *node.comparators]
            if any(isinstance(s, ast.Attribute) and s.attr in _FIELD_VOCABULARY for s in sides):
                continue
            constants = [s for s in sides if isinstance(s, ast.Constant)]
            constants += [e for s in sides if isinstance(s, ast.Tuple | ast.List | ast.Set) for e in s.elts]
            if any(isinstance(c, ast.Constant) and c.value in names for c in constants):
                found.append(f"{path.relative_to(package)}:{node.lineno}")
    return found


def test_no_module_outside_methods_tests_a_method_name():
    found = method_name_tests(PACKAGE)
    assert not found, "ask the method (spc_cli.methods) what it is, not its name: " + ", ".join(found)


def test_the_name_check_sees_a_method_name_test(tmp_path):
    fake = tmp_path / "spc_cli"
    (fake / "methods").mkdir(parents=True)
    (fake / "stage.py").write_text('def f(m):\n    a = m == "diffctrl"\n    return a or m in ("tpc", "x")\n')
    (fake / "methods" / "unit.py").write_text('def f(m):\n    return m == "diffctrl"\n')
    (fake / "config.py").write_text('def f(box):\n    return box.center == "nominal"\n')
    assert method_name_tests(fake) == ["stage.py:2", "stage.py:3"]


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


def test_no_function_is_longer_than_80_lines_nor_a_module_than_600():
    long = []
    for path in sorted(PACKAGE.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                length = node.end_lineno - node.lineno + 1
                if length > 80:
                    long.append(f"{path.relative_to(PACKAGE)}:{node.name} ({length} lines)")
    large = [
        f"{p.relative_to(PACKAGE)} ({n} lines)"
        for p in PACKAGE.rglob("*.py")
        if (n := len(p.read_text().splitlines())) > 600
    ]
    assert not long and not large, "split by what they do: " + ", ".join(long + large)


def test_the_report_builders_are_pure():
    # the report package builds text and figures; only the report stage reads artifacts and writes files
    wrong = imports()["report"] & {"stages", "cli", "api", "artifacts"}
    assert not wrong, f"spc_cli.report imports {sorted(wrong)}"
    for path in (PACKAGE / "report").rglob("*.py"):
        calls = {
            node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", "")
            for node in ast.walk(ast.parse(path.read_text()))
            if isinstance(node, ast.Call)
        }
        assert not calls & {"open", "savefig", "write_text", "write_bytes", "read_text", "to_csv", "mkdir"}, path


def _external_imports(path: Path) -> set[str]:
    """The top-level names of the packages a file imports from outside spc_cli (at any depth of the file)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            names.add(node.module.split(".")[0])
    return names - {"spc_cli"}


def test_only_the_reports_figures_module_imports_matplotlib():
    report = PACKAGE / "report"
    drawing = sorted(str(p.relative_to(PACKAGE)) for p in report.rglob("*.py") if "matplotlib" in _external_imports(p))
    assert drawing == ["report/figures.py"], drawing


def test_the_report_asks_no_system_kind_and_builds_no_task():
    # what differs by system comes in as the kind's ReportFacts (the report stage asks the kind): the report
    # imports no system and no stage, and names none of a kind's facts or its task
    wrong = imports()["report"] & {"systems", "stages"}
    assert not wrong, f"spc_cli.report imports {sorted(wrong)}"
    asked = {"system_kind", "tracks_reference", "deployment_metric", "has_ceiling", "build_task", "report_facts"}
    for path in sorted((PACKAGE / "report").rglob("*.py")):
        names = {
            node.attr if isinstance(node, ast.Attribute) else node.id
            for node in ast.walk(ast.parse(path.read_text()))
            if isinstance(node, ast.Attribute | ast.Name)
        }
        assert not names & asked, f"{path.relative_to(PACKAGE)} asks {sorted(names & asked)}"
    assert imports()["report_facts"] == set()  # plain data both the systems and the report can name


def test_the_report_s_modules_and_functions_are_short():
    # report/ and the report stage, by responsibility: no module over 600 lines, no function over 80
    paths = [*sorted((PACKAGE / "report").rglob("*.py")), PACKAGE / "stages" / "report.py"]
    long = []
    for path in paths:
        text = path.read_text()
        lines = text.count("\n")
        if lines > 600:
            long.append(f"{path.relative_to(PACKAGE)} ({lines} lines)")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and node.end_lineno - node.lineno + 1 > 80:
                long.append(f"{path.relative_to(PACKAGE)}:{node.name} ({node.end_lineno - node.lineno + 1} lines)")
    assert not long, "split by what they do: " + ", ".join(long)


def imports_of_test_modules(tests: Path) -> list[str]:
    """Every import of a test module (``test_*``) or of a conftest by a test module under ``tests``, as ``file:
    module`` (absolute and relative imports, at any depth of the file): what test modules share lives in
    tests/support/, fixtures in a conftest.py."""

    def is_test_module(module: str) -> bool:
        parts = module.split(".")
        return parts[0] == tests.name and any(p.startswith("test_") or p == "conftest" for p in parts[1:])

    found = []
    for path in sorted(tests.rglob("test_*.py")):
        package = [tests.name, *path.relative_to(tests).parent.parts]
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                modules = [a.name for a in node.names if is_test_module(a.name)]
            elif isinstance(node, ast.ImportFrom):
                base = package[: len(package) - node.level + 1] if node.level else []
                module = ".".join([*base, *([node.module] if node.module else [])])
                # ``from tests.core.test_lq import x``, or ``from tests.core import test_lq``
                names = [f"{module}.{a.name}" for a in node.names]
                modules = [module] if is_test_module(module) else [n for n in names if is_test_module(n)]
            else:
                continue
            found += [f"{path.relative_to(tests)}: {module}" for module in modules]
    return found


def test_no_test_module_imports_another_test_module(tmp_path):
    found = imports_of_test_modules(TESTS)
    assert not found, "share through tests/support/ or a conftest.py fixture, not a test module: " + ", ".join(found)
    # the check sees every form of such an import
    fake = tmp_path / "tests"
    (fake / "core").mkdir(parents=True)
    (fake / "core" / "test_a.py").write_text(
        "from .test_b import x\nfrom . import test_c\nimport tests.core.test_d\n"
        "from tests.conftest import y\nfrom tests.support.common import ROOT\n"
    )
    (fake / "test_e.py").write_text("def f():\n    from tests.core.test_a import z\n")
    assert imports_of_test_modules(fake) == [
        "core/test_a.py: tests.core.test_b",
        "core/test_a.py: tests.core.test_c",
        "core/test_a.py: tests.core.test_d",
        "core/test_a.py: tests.conftest",
        "test_e.py: tests.core.test_a",
    ]
