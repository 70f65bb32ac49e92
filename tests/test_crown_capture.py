"""The crown through the whole pipeline: an eye-level orbit is `check` for the crown,
the same orbit with a pass over the top of the head is not, and its scalp map paints
no more than 0.5% of the crown with another surface's colour. Two 250-frame 1080p
captures (`benchmarks/bench_crown.py`), about seven minutes: marked slow."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import run_benchmark


@pytest.mark.slow
def test_a_pass_over_the_top_films_the_crown(tmp_path: Path):
    rec = run_benchmark("bench_crown.py", tmp_path, "crown")
    orbit, top = rec["orbit"], rec["orbit_and_top_pass"]
    assert orbit["crown_check"] and orbit["crown_seen_share"] < 0.2
    assert not top["crown_check"] and top["crown_seen_share"] > 0.8
    assert top["scalp_map_crown"]["room_coloured_fraction"] <= 0.005
    assert top["scalp_map_crown"]["shown_fraction"] > 0.9
    # the orbit's crown is hatched, not painted with the room
    assert orbit["scalp_map_crown"]["room_coloured_fraction"] <= 0.005
    assert rec["meets_target"]
