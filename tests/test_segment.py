"""G's silhouette refined to the head's outline in the frame (`refine: image`)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from headfit.core.errors import HeadfitError
from headfit.recon.segment import RIM, SilhouetteConfig, refine

H, W = 480, 640
CENTRE, RADIUS = (320, 260), 120


def scene(background: tuple[int, int, int], seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A frame: a skin-coloured disc with faint noise on a mottled background, and
    the disc's true mask."""
    rng = np.random.default_rng(seed)
    noise = cv2.GaussianBlur(rng.normal(0, 1, (H, W)), (0, 0), 6)
    noise /= noise.std()
    image = np.empty((H, W, 3))
    image[:] = background
    image += 25 * noise[..., None]
    truth = np.zeros((H, W), np.uint8)
    cv2.circle(truth, CENTRE, RADIUS, 1, -1)
    skin = np.array([90.0, 120.0, 170.0]) + 3 * rng.normal(0, 1, (H, W, 1))
    image[truth > 0] = skin[truth > 0]
    return np.clip(image, 0, 255).astype(np.uint8), truth


def topless(truth: np.ndarray, cut_px: int) -> np.ndarray:
    """The disc with its top `cut_px` rows gone: G with a hole at the top of the head,
    its straight top edge marked as the hole's rim (as the silhouettes stage does)."""
    g = truth.copy() * 255
    top = CENTRE[1] - RADIUS + cut_px
    g[:top] = 0
    g[top, g[top] > 0] = RIM
    return g


def test_the_outline_returns_over_a_hole_at_the_top():
    image, truth = scene((60, 160, 100))
    g = topless(truth, 40)
    mask, figures = refine(image, g, SilhouetteConfig(refine="image"))
    assert figures["refined"] and figures["added_px"] > 0.8 * int(((truth > 0) & (g == 0)).sum())
    head = mask > 0
    # the top of the outline within 2 px of the disc's, and the whole mask close to it
    assert abs(np.nonzero(head.any(axis=1))[0].min() - (CENTRE[1] - RADIUS)) <= 2
    iou = (head & (truth > 0)).sum() / (head | (truth > 0)).sum()
    assert iou > 0.98
    g_iou = ((g > 0) & (truth > 0)).sum() / ((g > 0) | (truth > 0)).sum()
    assert g_iou < 0.97  # G's own mask was measurably wrong
    again, _ = refine(image, g, SilhouetteConfig(refine="image"))
    assert np.array_equal(mask, again)  # seeded: the same cut every run


def test_the_outline_moves_at_most_the_band():
    """A hole deeper than the band: the outline stops within the band of G's."""
    image, truth = scene((60, 160, 100))
    g = topless(truth, 90)
    cfg = SilhouetteConfig(refine="image", band=0.1, max_change=1.0)
    mask, _ = refine(image, g, cfg)
    top_g = np.nonzero((g > 0).any(axis=1))[0].min()
    top = np.nonzero((mask > 0).any(axis=1))[0].min()
    margin = cfg.band * np.sqrt((g > 0).sum())
    assert 0 < top_g - top <= margin + 2


def test_where_g_is_whole_its_outline_stays():
    """G's outline without a rim (a surface turning away) stays where it is, even with
    a patch of the head's colour touching it outside; with a `tolerance` the cut
    may move it by that much at most."""
    image, truth = scene((60, 160, 100))
    patch = (CENTRE[0] + RADIUS - 5, 200), (CENTRE[0] + RADIUS + 80, 320)
    cv2.rectangle(image, *patch, (90, 120, 170), -1)
    g = truth * 255
    mask, figures = refine(image, g, SilhouetteConfig(refine="image"))
    assert np.array_equal(mask, g) and not figures["refined"]
    g = topless(truth, 40)  # a rim at the top, far from the patch
    mask, figures = refine(image, g, SilhouetteConfig(refine="image"))
    assert figures["refined"] and np.array_equal(mask[200:] > 0, g[200:] > 0)
    cfg = SilhouetteConfig(refine="image", tolerance=0.02)
    mask, figures = refine(image, g, cfg)
    right = np.nonzero((mask[200:320] > 0).any(axis=0))[0].max()
    assert right - (CENTRE[0] + RADIUS) <= cfg.tolerance * np.sqrt((g > 0).sum()) + 2


def test_a_background_of_the_heads_colour_keeps_gs_mask():
    """When the cut would move too much of the mask (the room is the head's colour),
    the frame keeps G's mask and says why."""
    image, truth = scene((170, 120, 90))  # noise aside, the background is skin-like
    image[:] = np.array([90, 120, 170], np.uint8)
    g = topless(truth, 10)
    mask, figures = refine(image, g, SilhouetteConfig(refine="image", max_change=0.05))
    assert not figures["refined"] and "changes" in figures["reason"]
    assert np.array_equal(mask > 0, g > 0)


def test_refine_rejects_bad_options_and_sizes():
    with pytest.raises(HeadfitError, match="refine must be none or image"):
        SilhouetteConfig(refine="grabcut")
    with pytest.raises(HeadfitError, match="core < band"):
        SilhouetteConfig(band=0.05, core=0.1)
    image, truth = scene((60, 160, 100))
    with pytest.raises(HeadfitError, match="differ in size"):
        refine(image[:100], truth, SilhouetteConfig(refine="image"))


def test_the_schema_defaults_are_the_dataclass():
    import dataclasses
    from pathlib import Path

    import yaml

    root = Path(__file__).resolve().parents[1]
    schema = yaml.safe_load((root / "workflow/schemas/config.schema.yaml").read_text())
    props = schema["properties"]["silhouettes"]["properties"]
    want = {f.name: f.default for f in dataclasses.fields(SilhouetteConfig)}
    assert {k: v["default"] for k, v in props.items()} == want


def test_the_rim_value_is_the_one_the_silhouettes_write():
    from headfit.core import render
    from headfit.fit import scalp

    assert RIM == render.RIM == scalp.RIM
