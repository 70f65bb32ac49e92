"""The scalp benchmark's truths at a step of the hair: a pixel of a smooth outer
surface in the air beside the hair's rim shows the skin the cameras see through
it (viewed truth), while the nearest surface is the hair (placed truth)."""

from __future__ import annotations

import json
import math
import sys

import numpy as np
import open3d as o3d
from conftest import ROOT

sys.path.insert(0, str(ROOT / "benchmarks"))
from bench_scalp import placed_truth, viewed_truth  # noqa: E402


def step_scene():
    """Skin on z = 0 (x > 0) and the hair's shell on z = 5 mm (x < 0), no wall
    between them; truth frame, mm."""
    quad = np.array([[0, 1, 2], [0, 2, 3]])
    skin = np.array([[0, -50, 0], [60, -50, 0], [60, 50, 0], [0, 50, 0]], np.float32)
    shell = np.array([[-60, -50, 5], [0, -50, 5], [0, 50, 5], [-60, 50, 5]], np.float32)
    v = np.concatenate([shell, skin])
    f = np.concatenate([quad, quad + 4]).astype(np.uint32)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(f))
    return scene, np.array([True, True, False, False])


def write_truth(video, camera_x: float) -> None:
    """A video's truth.json with one pinhole camera at (camera_x, 0, 300) mm looking
    down -z."""
    R = np.diag([1.0, -1.0, -1.0])
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = R, -R @ np.array([camera_x, 0.0, 300.0])
    truth = {
        "intrinsics": {
            "K": [[500, 0, 500], [0, 500, 500], [0, 0, 1]],
            "width": 1000,
            "height": 1000,
            "model": "PINHOLE",
        },
        "frames": [{"index": 0, "cam_from_world": m.tolist()}],
    }
    (video / "truth").mkdir()
    (video / "truth" / "truth.json").write_text(json.dumps(truth))


def test_the_viewed_truth_sees_the_skin_through_the_air_beside_the_hairs_rim(tmp_path):
    write_truth(tmp_path, 0.0)
    scene, is_hair = step_scene()
    # in the air 2 mm beside the rim at the shell's height; on the shell; on the skin
    # far from the step; facing away from the camera
    points = np.array([[2.0, 0, 5], [-10.0, 0, 5], [30.0, 0, 0], [30.0, 0, 0]])
    normals = np.array([[0, 0, 1.0], [0, 0, 1], [0, 0, 1], [0, 0, -1]])
    viewed = viewed_truth(scene, is_hair, points, normals, tmp_path)
    placed = placed_truth(scene, is_hair, points)
    assert viewed[:3].tolist() == [0.0, 1.0, 0.0]
    assert math.isnan(viewed[3])
    assert placed.tolist() == [True, True, False, False]


def test_a_ray_stopped_well_before_the_point_does_not_see_it(tmp_path):
    # the camera's ray meets the skin 20 mm before a point under it, which it
    # therefore does not see
    write_truth(tmp_path, 30.0)
    scene, is_hair = step_scene()
    point, normal = np.array([[30.0, 0, -20]]), np.array([[0, 0, 1.0]])
    assert math.isnan(viewed_truth(scene, is_hair, point, normal, tmp_path)[0])
