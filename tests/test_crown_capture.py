"""The crown through the whole pipeline: an eye-level orbit is `check` for the crown,
the same orbit with a pass over the top of the head is not, and its scalp map paints
no more than 0.5% of the crown with another surface's colour. Two 250-frame 1080p
captures (`benchmarks/bench_crown.py`), about seven minutes: marked slow."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ROOT


@pytest.mark.slow
def test_a_pass_over_the_top_films_the_crown(tmp_path: Path):
    r = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "bench_crown.py")]
        + ["--out", str(tmp_path / "bench"), "--cache", str(tmp_path / "cache")],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    rec = json.loads((tmp_path / "bench" / "crown.json").read_text())
    orbit, top = rec["orbit"], rec["orbit_and_top_pass"]
    assert orbit["crown_check"] and orbit["crown_seen_share"] < 0.2
    assert not top["crown_check"] and top["crown_seen_share"] > 0.8
    assert top["scalp_map_crown"]["room_coloured_fraction"] <= 0.005
    assert top["scalp_map_crown"]["shown_fraction"] > 0.9
    # the orbit's crown is hatched, not painted with the room
    assert orbit["scalp_map_crown"]["room_coloured_fraction"] <= 0.005
    assert rec["meets_target"]
