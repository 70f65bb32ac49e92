"""Checks of a model's landmarks against dlib on renders of its own shapes."""

from __future__ import annotations

import numpy as np

from headfit.core.dlib_face import detect_faces
from headfit.core.render import Scene, key_light, render_shaded
from headfit.models.build_open import orbit_camera
from headfit.models.model import JAWLINE, NON_JAWLINE, MorphableModel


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
    scene = Scene(threads=0)  # a developer check: every core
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


def synth_video_agreement(
    folder, max_yaw: float = 30.0, downscale: float = 2.0
) -> dict[str, float | int | None]:
    """dlib on a `headfit synth` video: the fraction of frames with |yaw| <= `max_yaw`
    where a face is found, and the RMS of its 68 points against the true landmark
    projections (fractions of the inter-ocular distance; jawline separately).
    Detection runs on frames shrunk by `downscale`, the predictor at full size."""
    import json
    from pathlib import Path

    import cv2

    folder = Path(folder)
    truth = json.loads((folder / "truth" / "truth.json").read_text())
    yaws = np.array([f["yaw_deg"] for f in truth["frames"]])
    cap = cv2.VideoCapture(str(folder / "video.mp4"))
    found = total = 0
    errs, jaw = [], []
    i = -1
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        i += 1
        if abs(yaws[i]) > max_yaw:
            continue
        total += 1
        faces = detect_faces(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB), downscale=downscale)
        if not faces:
            continue
        found += 1
        gt = np.array(truth["landmarks"][i]["points"])
        face = min(faces, key=lambda f: np.linalg.norm(f.points.mean(0) - gt.mean(0)))
        e = np.linalg.norm(face.points - gt, axis=1) / np.linalg.norm(gt[36] - gt[45])
        errs.append(np.sqrt(np.mean(e[NON_JAWLINE] ** 2)))
        jaw.append(np.sqrt(np.mean(e[JAWLINE] ** 2)))
    return {
        "frames_within_yaw": total,
        "found_fraction": found / max(total, 1),
        "rms_iod_no_jawline": float(np.sqrt(np.mean(np.square(errs)))) if errs else None,
        "rms_iod_jawline": float(np.sqrt(np.mean(np.square(jaw)))) if jaw else None,
    }
