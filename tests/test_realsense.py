"""RealSense recordings: the real D435 recording in ../shared, round trips of ours,
the synthesiser's LiDAR capture, and corrupt files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from headfit.capture.realsense import read_recording, write_recording
from headfit.core.errors import InputError

REAL = (
    Path(__file__).resolve().parents[2]
    / "shared"
    / "data"
    / "realsense"
    / "single_depth_color_640x480.bag"
)


@pytest.mark.skipif(not REAL.is_file(), reason="../shared/data/realsense not present")
def test_reads_the_real_d435_recording():
    raw = read_recording(REAL, align=False)
    # 0.17 s: two depth frames, one colour frame (paired with both)
    assert len(raw.depth_m) == 2 and len(raw.color) == 2
    assert raw.timestamps_ms[1] - raw.timestamps_ms[0] == pytest.approx(166.7, abs=1.0)
    assert raw.depth_scale == pytest.approx(0.001)
    d = raw.depth_intrinsics
    assert (d.width, d.height) == (640, 480)
    assert d.fx == pytest.approx(390.43, abs=0.01) and d.ppx == pytest.approx(331.39, abs=0.01)
    aligned = read_recording(REAL)
    assert aligned.aligned_to_color
    c = aligned.color_intrinsics
    assert c.fx == pytest.approx(613.20, abs=0.01) and c.ppy == pytest.approx(239.18, abs=0.01)
    assert aligned.depth_intrinsics == c  # depth now in the colour camera
    depth = aligned.depth_m[0]
    assert depth.shape == (480, 640) and 0.3 < np.median(depth[depth > 0]) < 10.0
    assert aligned.color[0].shape == (480, 640, 3)


def test_write_then_read_round_trip(tmp_path: Path):
    K = np.array([[300.0, 0, 80], [0, 300.0, 60], [0, 0, 1]])
    rng = np.random.default_rng(0)
    depth = [rng.integers(300, 3000, (120, 160)).astype(np.uint16) for _ in range(4)]
    color = [rng.integers(0, 255, (120, 160, 3)).astype(np.uint8) for _ in range(4)]
    path = write_recording(tmp_path / "rec.db3", depth, color, K, fps=30)
    rec = read_recording(path, align=False)
    assert len(rec.depth_m) == 4 and len(rec.color) == 4
    for a, b in zip(rec.depth_m, depth, strict=True):
        assert np.allclose(a, b * 0.001, atol=1e-6)
    # registering depth to colour (identity extrinsics, same intrinsics) is exact
    aligned = read_recording(path)
    assert aligned.aligned_to_color
    assert np.allclose(aligned.depth_m[0], depth[0] * 0.001, atol=1e-6)
    assert all(np.array_equal(a, b) for a, b in zip(rec.color, color, strict=True))
    assert rec.depth_intrinsics.K == pytest.approx(K)
    assert not list(tmp_path.glob(".*tmp*"))


def test_synth_lidar_capture_sees_the_head(tmp_path: Path):
    from headfit.synth import synth

    cfg = synth.SynthConfig(seed=2, n_frames=2, width=160, height=90, lidar=True, lidar_frames=3)
    out = synth.run(cfg, tmp_path / "s")
    truth = synth.load_truth(out)
    assert len(truth["lidar"]["frames"]) == 3
    rec = read_recording(out / "truth" / "lidar.db3")
    assert len(rec.depth_m) == 3
    mid = rec.depth_m[1]  # the frontal view, 0.5 m from the head centre
    centre = mid[200:280, 280:360]
    assert 0.35 < np.median(centre[centre > 0]) < 0.5
    assert (mid > 0).mean() > 0.9


@pytest.mark.parametrize(
    ("content", "needle"), [(b"", "empty"), (b"not a bag at all" * 64, "not a readable")]
)
def test_corrupt_recordings_are_named(tmp_path: Path, content: bytes, needle: str):
    p = tmp_path / "broken.bag"
    p.write_bytes(content)
    with pytest.raises(InputError, match=needle) as err:
        read_recording(p)
    assert "broken.bag" in str(err.value)
