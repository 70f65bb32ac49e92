"""The one camera model: projection, rays and the views built on it."""

from __future__ import annotations

import numpy as np
import pycolmap
import pytest

from headfit.core.cameras import Camera, in_frame, project
from headfit.core.render import look_at
from headfit.recon.views import View, cropped_view, scaled_view


def _points(n: int = 500) -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.normal(scale=[0.4, 0.3, 0.3], size=(n, 3))


def test_projection_and_rays_are_inverse_with_and_without_distortion():
    R, t = look_at(np.array([0.3, -0.2, -4.0]), np.zeros(3))
    lenses = [
        pycolmap.Camera(model="PINHOLE", width=640, height=480, params=[700, 690, 321, 239]),
        pycolmap.Camera(
            model="SIMPLE_RADIAL", width=640, height=480, params=[700, 320, 240, -0.08]
        ),
    ]
    X = _points()
    for lens in lenses:
        cam = Camera("f.jpg", lens, R, t)
        uv, z = project(X, cam)
        assert np.allclose(z, cam.to_camera(X)[:, 2])
        # the same pixels as COLMAP's own projection
        assert np.allclose(uv, lens.img_from_cam(cam.to_camera(X)), atol=1e-9)
        rays = cam.rays(uv)
        back = rays[:, :3] + rays[:, 3:] * np.linalg.norm(X - cam.centre, axis=1)[:, None]
        assert np.abs(back - X).max() < 1e-5  # float32 rays
    # behind the camera: no pixel, and never inside the frame
    behind = cam.centre + 2.0 * (cam.centre - X[:3])
    uv, z = project(behind, cam)
    assert np.isnan(uv).all() and (z < 0).all() and not in_frame(uv, cam).any()


def test_pinhole_cameras_and_the_dense_working_views_share_the_model():
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    R, t = np.eye(3), np.array([0.0, 0.0, 5.0])
    cam = Camera.pinhole(K, 640, 480, R, t, "a.jpg")
    assert np.array_equal(cam.K, K) and cam.K.flags.c_contiguous and cam.size == (640, 480)
    view = View.of("a.jpg", K, R, t, 640, 480, np.arange(3), camera_id=2)
    X = _points()
    assert np.array_equal(project(X, view)[0], project(X, cam)[0])
    # the working view at half size and cropped: the same points move accordingly
    half = scaled_view(view, 2)
    assert isinstance(half, View) and half.size == (320, 240) and half.camera_id == 2
    assert np.allclose(project(X, half)[0], project(X, view)[0] / 2)
    box = cropped_view(view, (100, 50, 400, 300))
    assert box.size == (300, 250)
    assert np.allclose(project(X, box)[0], project(X, view)[0] - [100, 50])
    # every pixel ray of the grid passes through its pixel centre
    grid = cam.pixel_rays()
    assert grid.shape == (480, 640, 6)
    p = grid[10, 20, :3] + grid[10, 20, 3:] * 3.0
    assert project(p[None].astype(float), cam)[0][0] == pytest.approx([20.5, 10.5], abs=1e-3)


def test_one_camera_type_one_projection_one_scene_builder_one_vertex_normals():
    """headfit holds each of these once: a second copy is a defect this test names."""
    import re
    from pathlib import Path

    root = Path(__file__).parents[1] / "headfit"
    where: dict[str, list[str]] = {}
    patterns = {
        # a single pose's rotation (batched poses of the solvers are arrays of them)
        "a pose's fields": r"^    R: np\.ndarray  # \(3, 3\) cam_from_world",
        "RaycastingScene": r"RaycastingScene\(",
        "img_from_cam": r"\.img_from_cam\(",
        "vertex_normals": r"^def vertex_normals\(",
        "K @ points": r"@ K\.T|@ \w+\.K\.T",
    }
    for path in sorted(root.rglob("*.py")):
        text = path.read_text()
        for name, pat in patterns.items():
            if re.search(pat, text, re.M):
                where.setdefault(name, []).append(path.relative_to(root).as_posix())
    # the dense views are Cameras (a subclass), the hull's frames hold one;
    # undistort_maps builds the working image's remap from the lens model itself
    assert where["a pose's fields"] == ["core/cameras.py"], where
    assert "class View(Camera)" in (root / "recon/views.py").read_text()
    assert "    camera: Camera" in (root / "recon/hull.py").read_text()
    assert where["RaycastingScene"] == ["core/render.py"], where
    assert where["img_from_cam"] == ["core/cameras.py", "recon/views.py"], where
    assert where["vertex_normals"] == ["core/geometry.py"], where
    assert "K @ points" not in where, where
