"""Hair told from skin by colour: the subject's own skin, learnt from their face.

G's geometry alone cannot tell hair a few millimetres thick from the model's error
on a bald head (stage 1's S_front is that far off the skull); colour can, where the
hair is darker than the skin or of another hue. Each point (SfM space, on G) takes
the median colour over the frames that see it (in the frame, facing the camera
within `MAX_ANGLE_DEG`, not hidden behind G); the skin's colour is the median over
the face's points, its spread their median absolute deviation (floored: a face of
one even tone still varies with the light). In the features

    log(R + G + B) (brightness), log(R / G), log(B / G) (hue),

a scalp point is hair where it is darker than the skin by more than `k` spreads, or
its hue departs from the skin's by more than `k` spreads other than by paling
towards grey. Brighter or paler than the skin is never hair: a bald scalp's sheen
mixes white light in. Grey or white hair on fair skin pales the same way and reads
as skin: colour cannot decide it, and G's thickness is then the only evidence.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from headfit.core.cameras import Camera, in_frame, project
from headfit.core.render import Scene

MAX_ANGLE_DEG = 70.0
MAX_VIEWS = 24  # views sampled for colour (evenly over those given)
FLOOR = np.array([0.25, 0.04, 0.04])  # least spread of (brightness, hue, hue)


def point_colours(
    points_sfm: np.ndarray,
    normals_sfm: np.ndarray,
    views: Sequence[Camera],
    images: Sequence[Path],
    scene: Scene,
) -> tuple[np.ndarray, np.ndarray]:
    """Median RGB (N, 3) in [0, 1] of each point over the views that see it (NaN
    where none does) and how many did. `scene` holds G in SfM space."""
    n = len(points_sfm)
    pick = np.unique(np.linspace(0, len(views) - 1, min(MAX_VIEWS, len(views))).astype(int))
    samples = np.full((len(pick), n, 3), np.nan, np.float32)
    cos_max = np.cos(np.radians(MAX_ANGLE_DEG))
    for k, i in enumerate(pick):
        image = cv2.imread(str(images[i]), cv2.IMREAD_COLOR)
        if image is None:
            continue
        v = views[i]
        to_cam = v.centre - points_sfm
        dist = np.linalg.norm(to_cam, axis=1)
        facing = (normals_sfm * to_cam).sum(axis=1) > cos_max * dist
        uv, _ = project(points_sfm, v)
        ok = facing & in_frame(uv, v)
        if not ok.any():
            continue
        ok[ok] = scene.visible(points_sfm[ok], v, 0.01 * float(np.median(dist)))
        h, w = image.shape[:2]
        # a frame read at another size than the camera's (scaled pixel grid)
        uv = uv * np.array([w / v.width, h / v.height])
        px = np.clip(np.round(uv[ok]).astype(int), 0, [w - 1, h - 1])
        samples[k, ok] = image[px[:, 1], px[:, 0], ::-1] / 255.0  # BGR -> RGB
    seen = np.isfinite(samples[..., 0]).sum(axis=0)
    with warnings.catch_warnings():  # a point no view sees: NaN, as meant
        warnings.simplefilter("ignore", RuntimeWarning)
        colour = np.nanmedian(samples, axis=0) if len(pick) else np.full((n, 3), np.nan)
    return colour, seen


def features(rgb: np.ndarray) -> np.ndarray:
    """(N, 3): log brightness and the two log hue ratios of RGB (N, 3)."""
    c = np.maximum(rgb, 1.0 / 255.0)
    return np.stack(
        [np.log(c.sum(axis=1)), np.log(c[:, 0] / c[:, 1]), np.log(c[:, 2] / c[:, 1])], axis=1
    )


def skin_model(face_rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The skin's centre and spread (3,) in `features` of the face's colours (N, 3)
    (unseen rows NaN), or None where fewer than 20 are seen."""
    face = features(face_rgb[np.isfinite(face_rgb).all(axis=1)])
    if len(face) < 20:
        return None
    centre = np.median(face, axis=0)
    return centre, np.maximum(1.4826 * np.median(np.abs(face - centre), axis=0), FLOOR)


def colour_scores(rgb: np.ndarray, centre: np.ndarray, spread: np.ndarray) -> dict[str, np.ndarray]:
    """How far colours (N, 3) lie from the skin's, in the skin's spreads: `darker`
    (brightness below the skin's), `hue` (the hue's departure other than a paling
    towards grey) and `paler` (brighter, or paling towards grey: white light mixed
    in, or grey hair; colour cannot tell them apart), and paler's two parts,
    `brighter` and `greyer`."""
    f = features(rgb)
    dev = f[:, 1:] - centre[1:]
    u = centre[1:] / max(float(np.linalg.norm(centre[1:])), 1e-6)
    along = dev @ u  # negative: paler, towards grey along the skin's own hue
    across = np.linalg.norm(dev - along[:, None] * u, axis=1)
    s_hue = float(spread[1:].max())
    brighter = (f[:, 0] - centre[0]) / spread[0]
    greyer = -along / s_hue
    return {
        "darker": -brighter,
        "hue": np.maximum(across, along) / s_hue,
        "paler": np.maximum(brighter, greyer),
        "brighter": brighter,
        "greyer": greyer,
    }


def hair_by_colour(
    scalp_rgb: np.ndarray, face_rgb: np.ndarray, k: float
) -> tuple[np.ndarray, dict[str, Any]]:
    """(N,) bool, scalp points whose colour is hair's against the face's skin (see
    module doc; unseen points are not hair), and the skin model's record."""
    seen = np.isfinite(scalp_rgb).all(axis=1)
    hair = np.zeros(len(scalp_rgb), bool)
    skin_fit = skin_model(face_rgb)
    if skin_fit is None:
        n = int(np.isfinite(face_rgb).all(axis=1).sum())
        return hair, {"reason": f"the face is seen in too few points ({n}) for its skin"}
    centre, spread = skin_fit
    sc = colour_scores(scalp_rgb[seen], centre, spread)
    hair[seen] = (sc["darker"] > k) | (sc["hue"] > k)
    skin = np.median(face_rgb[np.isfinite(face_rgb).all(axis=1)], axis=0)
    return hair, {
        "skin_rgb": [round(float(x), 4) for x in skin],
        "skin_spread": [round(float(x), 4) for x in spread],
        "k": k,
        "scalp_seen_share": round(float(seen.mean()), 4),
        "scalp_hair_share": round(float(hair[seen].mean()), 4) if seen.any() else 0.0,
    }
