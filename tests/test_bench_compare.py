"""The baseline comparison's arithmetic: how much worse today's figure is, by the
figure's own sense (an error grows, a completeness shrinks)."""

from __future__ import annotations

import math
import sys

from conftest import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
from bench_compare import compare, means, worse_pct  # noqa: E402


def test_worse_pct_follows_the_figures_sense():
    assert worse_pct(0.659, 0.7096, higher_is_better=False) == 7.68
    assert worse_pct(1.2086, 0.6162, higher_is_better=False) == -49.02
    assert worse_pct(1.0, 0.993, higher_is_better=True) == 0.7
    assert worse_pct(0.9, 0.95, higher_is_better=True) == -5.56
    assert worse_pct(0.0, 0.0, higher_is_better=False) is None
    assert math.isinf(worse_pct(0.0, 0.1, higher_is_better=False))
    assert worse_pct(0.0, 0.1, higher_is_better=True) == 0.0


def test_compare_reports_each_shared_figure_and_the_worst():
    old = {"g_mean_error_mm": 0.69, "g_completeness_top_5mm": 1.0, "scalp_surface_mm_final": 1.2}
    new = {"g_mean_error_mm": 0.7096, "g_completeness_top_5mm": 0.993, "other": 3.0}
    out = compare(old, new)
    assert set(out["figures"]) == {"g_mean_error_mm", "g_completeness_top_5mm"}
    assert out["figures"]["g_mean_error_mm"] == {
        "baseline": 0.69,
        "today": 0.7096,
        "worse_pct": 2.84,
    }
    assert out["worst_pct"] == 2.84
    assert compare({}, {})["worst_pct"] is None


def test_only_judged_figures_set_the_worst():
    # a dimension is reported (it says why a ratio moved) but is not judged
    old = {"breadth_error_mm": 0.07, "ratio_error_pct_height_width": 2.11}
    new = {"breadth_error_mm": 3.27, "ratio_error_pct_height_width": 0.33}
    out = compare(old, new)
    assert out["figures"]["breadth_error_mm"]["worse_pct"] == 4571.43
    assert out["worst_pct"] == -84.36


def test_means_over_subjects_keep_shared_figures():
    m = means([{"a": 1.0, "b": 2.0}, {"a": 2.0}, {"a": 4.5, "b": 1.0}])
    assert m == {"a": 2.5}
    assert means([]) == {}
