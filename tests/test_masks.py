"""Reference masks: orientation, the cut below the chin, and the silhouette IoU."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pycolmap
import pytest
import trimesh
from PIL import Image

from headfit.capture.masks import find_mask, load_mask, silhouette_iou
from headfit.core.cameras import Camera
from headfit.core.errors import InputError
from headfit.recon.silhouettes import make_scene, silhouette


def _view() -> Camera:
    cam = pycolmap.Camera.create_from_model_name(1, "PINHOLE", 800.0, 640, 480)
    return Camera("0000.jpg", cam, np.eye(3), np.array([0.0, 0.0, 5.0]))


def test_a_mask_stored_as_shot_is_turned_upright(tmp_path: Path):
    upright = np.zeros((300, 200), np.uint8)  # portrait, as displayed
    upright[:50, :40] = 255  # top-left corner
    # the camera stored it landscape, EXIF 6 asks the viewer to turn it clockwise
    Image.fromarray(upright).transpose(Image.Transpose.ROTATE_90).save(tmp_path / "P_mask.png")
    frame = {"width": 100, "height": 150, "exif_orientation": 6, "source_size": [200, 300]}
    m = load_mask(find_mask(tmp_path, "P.JPG"), frame)
    assert m.shape == (150, 100) and m[:25, :20].all() and not m[30:].any()
    # already upright: kept as it is
    Image.fromarray(upright).save(tmp_path / "Q.png")
    assert load_mask(find_mask(tmp_path, "Q.JPG"), frame)[:25, :20].all()
    Image.fromarray(np.zeros((10, 50), np.uint8)).save(tmp_path / "R.png")
    with pytest.raises(InputError, match="a 50x10 mask for a 100x150 frame"):
        load_mask(tmp_path / "R.png", frame)
    assert find_mask(tmp_path, "S.JPG") is None


def test_silhouette_iou_is_one_for_its_own_silhouette_and_cut_below_the_chin():
    view = _view()
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    scene = make_scene(np.asarray(sphere.vertices), np.asarray(sphere.faces), threads=1)
    own = silhouette(scene, view) > 0
    # chin at the sphere's centre, up = image up (-y in the camera): the lower half goes
    chin, up = np.zeros(3), np.array([0.0, -1.0, 0.0])
    assert silhouette_iou(scene, view, own, chin, up) == pytest.approx(1.0)
    lower = own.copy()
    lower[:240] = False  # a mask of the lower half only: nothing of it above the chin
    assert silhouette_iou(scene, view, lower, chin, up) == pytest.approx(0.0, abs=0.02)
    shifted = np.roll(own, 40, axis=1)  # 40 px to the right, radius 160 px
    iou = silhouette_iou(scene, view, shifted, chin, up)
    assert 0.6 < iou < 0.8


def test_the_evaluations_mask_iou_scores_a_mesh_against_masks_of_frames():
    from headfit.evaluate.evaluation import mask_iou

    view = _view()
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    own = silhouette(make_scene(v, f, threads=1), view) > 0
    chin_up = (np.array([0.0, 2.0, 0.0]), np.array([0.0, 1.0, 0.0]))  # the cut below the frame
    assert mask_iou(v, f, [(view, own)], chin_up) == pytest.approx(1.0)
    # a sphere of 0.9 the radius against those masks: IoU about 0.81 (areas)
    assert mask_iou(0.9 * v, f, [(view, own)], chin_up) == pytest.approx(0.81, abs=0.02)
