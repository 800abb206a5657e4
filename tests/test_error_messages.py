"""The core's refusals say what is wrong in one line (shapes, an indefinite Riccati step, an
unsolved QP), the full model names its parameters by entry, and the DARE weight is python-control's."""

from __future__ import annotations

from spc_cli.systems import full_linear_model


def test_the_full_model_names_each_entry_by_row_and_column():
    names = full_linear_model(2, 3).names
    assert names == ("A[0,0]", "A[0,1]", "A[1,0]", "A[1,1]", "B[0,0]", "B[0,1]", "B[0,2]", "B[1,0]", "B[1,1]", "B[1,2]")
