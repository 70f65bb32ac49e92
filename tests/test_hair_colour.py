"""Hair told from skin by colour, against the face's own skin."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pycolmap

from headfit.core.cameras import Camera
from headfit.core.render import look_at, make_scene
from headfit.fit.hair_colour import hair_by_colour, point_colours

SKIN = np.array([0.62, 0.45, 0.36])


def _face(rng: np.random.Generator, n: int = 400) -> np.ndarray:
    """The face's colours: the skin under light from 0.6 to 1.2 of its level, a
    slight hue jitter, and some dark brows and eyes."""
    light = rng.uniform(0.6, 1.2, (n, 1))
    face = SKIN * light * rng.normal(1.0, 0.01, (n, 3))
    face[: n // 10] = [0.15, 0.10, 0.08]  # brows
    return face


def test_dark_fair_and_black_hair_are_hair_and_lit_or_shaded_skin_is_not():
    rng = np.random.default_rng(3)
    face = _face(rng)
    cases = {
        "dark": ([0.16, 0.11, 0.08], True),
        "black": ([0.06, 0.05, 0.05], True),
        "fair": ([0.62, 0.50, 0.32], True),
        "skin in shade": (SKIN * 0.55, False),
        "skin with a sheen": (0.7 * SKIN + 0.3, False),  # brighter and paler
    }
    for name, (rgb, is_hair) in cases.items():
        scalp = np.asarray(rgb) * rng.normal(1.0, 0.01, (50, 3))
        hair, rec = hair_by_colour(scalp, face, 4.0)
        assert hair.mean() == (1.0 if is_hair else 0.0), (name, hair.mean(), rec)
    # unseen scalp points are not hair; a face seen in too few points decides nothing
    scalp = np.full((10, 3), np.nan)
    assert not hair_by_colour(scalp, face, 4.0)[0].any()
    hair, rec = hair_by_colour(np.tile([0.06, 0.05, 0.05], (5, 1)), face[:5], 4.0)
    assert not hair.any() and "too few points" in rec["reason"]


def test_point_colours_reads_each_point_where_it_is_seen_and_not_behind_g(tmp_path: Path):
    # G: a square in the plane z = 0, seen from z = 5 by one camera whose image is
    # red on its left half and green on its right
    g = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0.0]])
    g_faces = np.array([[0, 1, 2], [0, 2, 3]])
    cam = pycolmap.Camera.create_from_model_name(1, "PINHOLE", 200.0, 100, 100)
    R, t = look_at(np.array([0.0, 0.0, 5.0]), np.zeros(3), up=(0.0, 1.0, 0.0))
    view = Camera("0000.jpg", cam, R, t)
    image = np.zeros((100, 100, 3), np.uint8)
    image[:, :50] = (0, 0, 255)  # BGR red
    image[:, 50:] = (0, 255, 0)
    cv2.imwrite(str(tmp_path / "0000.png"), image)
    left, right = view.centre + np.array([-0.5, 0, -5.0]), np.array([0.5, 0.2, 0.0])
    points = np.array([left, right, [0.0, 0.0, -0.5]])  # the last is behind G
    normals = np.tile([0.0, 0.0, 1.0], (3, 1))
    scene = make_scene(g, g_faces, threads=1)
    colour, seen = point_colours(points, normals, [view], [tmp_path / "0000.png"], scene)
    side = int(round(view.project(left[None])[0][0, 0])) < 50
    assert seen.tolist() == [1, 1, 0]
    assert np.allclose(colour[0], [1, 0, 0] if side else [0, 1, 0], atol=0.01)
    assert np.allclose(colour[1], [0, 1, 0], atol=0.01)
    assert np.isnan(colour[2]).all()
