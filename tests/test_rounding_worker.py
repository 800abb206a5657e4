"""The rounding probe's second numeric path: a worker process under another BLAS kernel (stages/rounding.py)."""

from __future__ import annotations

import os

import numpy as np
import pytest

from spc_cli.errors import NumericalError
from spc_cli.stages.rounding import OtherRounding, blas_kernels, other_kernel

needs_another_kernel = pytest.mark.skipif(other_kernel() is None, reason="this BLAS offers no other kernel")


@needs_another_kernel
def test_the_worker_runs_another_blas_kernel_and_says_which():
    other = OtherRounding()
    try:
        theirs = other.run(blas_kernels)
        assert theirs and theirs != blas_kernels()
        assert other.path == f"BLAS kernel {'/'.join(theirs)} instead of {'/'.join(blas_kernels())}"
    finally:
        other.close()


@needs_another_kernel
def test_a_product_rounds_differently_in_the_worker():
    # the reason for the worker: a 64x64 product's last bits depend on the kernel (measured on this machine's
    # default kernel against Prescott); the same product in the parent is bit-identical run to run
    other = OtherRounding()
    try:
        ours, theirs = _product(), other.run(_product)
        assert np.array_equal(ours, _product())
        assert not np.array_equal(ours, theirs)
        np.testing.assert_allclose(theirs, ours, rtol=1e-12)
    finally:
        other.close()


def _product() -> np.ndarray:
    a = np.random.default_rng(3).normal(size=(64, 64))
    return a @ a.T


def test_the_worker_imports_this_package_not_a_checkout_in_the_working_directory(tmp_path, monkeypatch):
    # a folder named like the package in the working directory (a fresh clone of another version, say) must not
    # shadow the package this process runs
    (tmp_path / "spc_cli").mkdir()
    (tmp_path / "spc_cli" / "__init__.py").write_text("raise ImportError('the wrong spc_cli')\n")
    monkeypatch.chdir(tmp_path)
    other = OtherRounding()
    try:
        assert other.run(os.getcwd) == str(tmp_path)
    finally:
        other.close()


def test_a_failure_in_the_worker_is_a_numerical_error_with_its_message():
    other = OtherRounding()
    try:
        with pytest.raises(NumericalError, match="ValueError: math domain error"):
            other.run(_fails)
        assert other.run(int, "7") == 7  # the worker goes on serving after a failed call
    finally:
        other.close()


def _fails():
    import math

    return math.log(-1.0)
