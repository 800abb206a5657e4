"""make mutate refuses bad input with one line (issue 17): an unknown module, a dirty tree, a bad budget."""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests.support.mutation import (
    CORE_MODULES,
    MutantSources,
    MutateError,
    module_of,
    parse_modules,
    require_clean_tree,
)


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
