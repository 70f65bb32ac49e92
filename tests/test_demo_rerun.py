"""Identical reruns of the demo cohort that `make run` processes: two complete runs
in two folders give the same metrics.json, meshes, images and tables (wall times
and logs aside; see headfit.reruns for the one floating-point tolerance and why).
About 30 minutes on 2 cores, so it is marked slow: `make test-slow`."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from conftest import ROOT, run_snakemake

from headfit.core.reruns import compare


@pytest.mark.slow
def test_two_runs_of_the_demo_cohort_give_the_same_outputs(tmp_path: Path):
    runs = []
    for name in ("first", "second"):
        w = tmp_path / name
        shutil.copytree(ROOT / "config", w / "config")
        proc = run_snakemake(
            w,
            *("--profile", str(ROOT / "profiles/default"), "--cores", "2"),
            *("--configfile", "config/demo/config.yaml"),
        )
        assert proc.returncode == 0, proc.stdout[-5000:] + proc.stderr[-5000:]
        runs.append(w / "results")
    assert len(list(runs[0].glob("*/*/eval/metrics.json"))) == 4
    assert len(list(runs[0].rglob("*.ply"))) > 20
    assert compare(*runs) == []
