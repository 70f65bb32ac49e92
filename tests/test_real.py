"""Both Livia passes (../shared/data/livia: photos around a marble head, portrait and
landscape mixed, other busts behind it) through the whole workflow, as a user runs
them, held to the real-capture targets, then the same passes converted to HEIC.
About twenty minutes on 2 cores, so it is marked slow (`make test-slow`); without
../shared/data/livia it is skipped with that reason."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import ROOT, run_benchmark

LIVIA = ROOT.parent / "shared" / "data" / "livia"


@pytest.mark.slow
@pytest.mark.skipif(not LIVIA.is_dir(), reason=f"{LIVIA} is not here (../shared/data/livia)")
def test_both_livia_passes_go_through_every_stage_within_reals_targets(tmp_path: Path):
    rec = run_benchmark("bench_real.py", tmp_path, "real")
    for name, p in rec["passes"].items():
        assert p["registered_fraction"] >= 0.9, name
        assert p["stage1_landmarks_rms_iod"] <= 0.06, name
        assert p["table2_withheld_no_jawline_iod"]["S_final"] <= 0.08, name
        t3 = p["table3_chamfer_G_mm"]
        assert t3["S_final"] <= 4.8 and p["final_best_table3"], (name, t3)
        # the real-photo target; the bun at the back of the neck is reached by stage 2's
        # surface term (0.910 / 0.905; 0.886 / 0.894 without it, docs/limits.md)
        assert p["mask_iou"]["S_final"] >= 0.90, (name, p["mask_iou"])
        assert p["g_mask_iou"] >= 0.96, name
        # the head is not passed on as wrong: QC's verdict is ok or check, not failed
        assert p["qc_verdict"] in ("ok", "check"), (name, p["qc_reasons"])
    assert rec["reproducibility_pct"]["head"] <= 1.3
    # the same photos as HEIC, stored losslessly so that the pixels are the same and
    # only the reading differs (orientation, EXIF camera, masks): the same registered
    # count and the same silhouette IoU within 0.005. (Lossy HEIC at quality 90
    # moves the IoU by up to 0.007, as re-encoding the JPEGs does: the pipeline's
    # answer to a re-encoding's pixel noise, docs/real-captures.md.)
    heic = run_benchmark(
        "bench_real.py", tmp_path, "real_heic_lossless", "--format", "heic", "--quality", "-1"
    )
    for name, p in rec["passes"].items():
        h = heic["passes"][name]
        assert h["registered"] == p["registered"], name
        assert abs(h["mask_iou"]["S_final"] - p["mask_iou"]["S_final"]) <= 0.005, (name, h, p)
