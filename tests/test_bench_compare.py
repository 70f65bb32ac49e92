"""The baseline comparison's arithmetic: how much worse today's figure is, by the
figure's own sense (an error grows, a completeness shrinks)."""

from __future__ import annotations

import math
import sys

from conftest import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
from bench_compare import compare, worse_pct  # noqa: E402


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
