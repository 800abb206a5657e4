"""`make bench`'s rounding-probe section (tests/support/bench_probe.py): its table and its sentence on whether the
two ways wrote the same numbers, from the rows."""

from __future__ import annotations

import pandas as pd

from tests.support.bench_probe import probe_section


def _rows(same: bool) -> pd.DataFrame:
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
    md = "\n".join(probe_section(_rows(same=True)))
    assert "| linear-lag refine | 20.0 | 34.0 | 1.70× |" in md and "| linear-lag evaluate | 5.0 | 8.0 | 1.60× |" in md
    assert "(5 methods)" in md and "is the same." in md and "NOT" not in md
    assert "refine gradient" not in md  # another benchmark's row is not this section's


def test_the_section_says_so_when_one_stage_wrote_other_numbers():
    assert "is NOT the same." in "\n".join(probe_section(_rows(same=False)))


def test_no_section_without_its_rows():
    assert probe_section(_rows(True)[lambda f: f.benchmark == "kernels"]) == []
