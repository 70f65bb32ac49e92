"""Checks of a model's landmarks against dlib on renders of its own shapes."""

from __future__ import annotations

import numpy as np

from headfit.dlib_face import detect_faces
from headfit.model import JAWLINE, NON_JAWLINE, MorphableModel
from headfit.model_build import orbit_camera
from headfit.render import Scene, key_light, render_shaded


def landmark_agreement(
    model: MorphableModel,
    vertices: np.ndarray,
    yaw_deg: float,
    pitch_deg: float = 0.0,
    size: int = 800,
    light: str = "key",
) -> dict[str, float | bool]:
    """Render `vertices` (model space, mm) and compare dlib's 68 points with the
    model's landmarks projected by the same camera.

    Returns RMS errors as fractions of the inter-ocular distance (outer eye corners
    36-45 of the projected model landmarks), jawline (0-16) and the rest separately.
    """
    scene = Scene()
    scene.add(vertices, model.faces)
    cam = orbit_camera(vertices.mean(axis=0), yaw_deg, pitch_deg, distance=600.0, size=size)
    img = render_shaded(scene, cam, light_dir=key_light(cam) if light == "key" else None)
    truth, _ = cam.project(model.landmarks(vertices))
    faces = detect_faces(img)
    if not faces:
        return {"found": False}
    centre = truth.mean(axis=0)
    face = min(faces, key=lambda f: np.linalg.norm(f.points.mean(axis=0) - centre))
    iod = float(np.linalg.norm(truth[36] - truth[45]))
    err = np.linalg.norm(face.points - truth, axis=1)
    return {
        "found": True,
        "iod_px": iod,
        "rms_no_jaw": float(np.sqrt(np.mean(err[NON_JAWLINE] ** 2)) / iod),
        "rms_jaw": float(np.sqrt(np.mean(err[JAWLINE] ** 2)) / iod),
    }
