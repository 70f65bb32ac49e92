"""The scalp's zones, as hair loss is graded: frontal, mid-scalp, vertex (crown),
left and right temporal, occipital.

They are defined once, on the model's mean shape (model space, mm: y up, +z out of
the face), from its landmarks and ears, and read at any point of the topology (a
vertex, a texel, a scalp-map pixel: its barycentric point on the mean shape), so a
zone is the same anatomical patch on every subject and visit. Every border is a
level set of a smooth function of position, so on a map it is a smooth curve, not a
staircase of model faces.

- Directions are taken from the cranium's centre (the middle of the bounding box
  of the vertices that are neither face nor neck) in the model's axes, and laid
  out as the scalp map lays them: X = rho sin(azimuth), Z = rho cos(azimuth), in
  degrees, with rho the angle from straight up and the azimuth 0 at the face, 90
  degrees at the subject's left (+x). The zones' borders are lines of X and Z
  (straight lines in that layout; the scalp map, centred a little further
  forward, draws them as gentle curves): temporal (left where X > 0) where |X| >=
  `TEMPORAL_X_DEG` and Z >= `EAR_LINE_Z_DEG`; behind that line, occipital; in the
  central strip, frontal from `FRONTAL_Z_DEG` to the hairline, mid-scalp down to
  `VERTEX_Z_DEG`, vertex (the crown) down to `OCCIPITAL_Z_DEG`, occipital beyond.
- The hair-bearing scalp lies above the hairline, a height above the ears'
  midpoint that varies smoothly with the azimuth: at the face the trichion, one
  facial third above the glabella (the glabella to subnasale distance, landmarks
  21/22 and 33); above the ears the top of the ear; at the back the bottom of the
  ear (the nape). Between them it follows sin^2 of the azimuth (no kink at the
  ears).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from headfit.models.model import MorphableModel

ZONES = ("frontal", "mid_scalp", "vertex", "temporal_left", "temporal_right", "occipital")
NONE = -1  # not hair-bearing scalp (face, ears, neck)
# the borders, in degrees of the scalp map's X (lateral) and Z (towards the face);
# the apex lies near Z = 5, the front hairline near Z = 50, the nape near Z = -105
FRONTAL_Z_DEG = 20.0
VERTEX_Z_DEG = -10.0
OCCIPITAL_Z_DEG = -45.0
TEMPORAL_X_DEG = 40.0
EAR_LINE_Z_DEG = -20.0
# one colour per zone (RGB, 0-1) for the pictures
COLOURS = np.array(
    [
        [0.90, 0.62, 0.20],
        [0.35, 0.70, 0.35],
        [0.80, 0.30, 0.35],
        [0.30, 0.55, 0.85],
        [0.55, 0.40, 0.80],
        [0.85, 0.80, 0.30],
    ]
)


def cranium_centre(model: MorphableModel) -> np.ndarray:
    """(3,) model mm: the centre of the bounding box of the mean shape's vertices
    that are neither face nor neck (a mean of vertices would lean to the face,
    whose vertices are denser)."""
    mean = model.mean.astype(np.float64)
    keep = np.ones(len(mean), bool)
    for name in ("face", "neck"):
        if name in model.regions:
            keep &= ~model.regions[name]
    pts = mean[keep] if keep.any() else mean
    return 0.5 * (pts.min(axis=0) + pts.max(axis=0))


@dataclass(frozen=True)
class ZoneFrame:
    """The zones' reference on the mean shape (model mm): the head's centre, the
    ears' midpoint and the hairline's heights above it at the face, above the ears
    and at the back."""

    centre: np.ndarray  # (3,)
    ears: np.ndarray  # (3,)
    hairline_front_mm: float
    hairline_side_mm: float
    hairline_back_mm: float

    @classmethod
    def of(cls, model: MorphableModel) -> ZoneFrame:
        mean = model.mean.astype(np.float64)
        lm = model.landmarks(mean)
        ears = model.regions.get("ears")
        e = mean[ears] if ears is not None else np.zeros((0, 3))
        left, right = e[e[:, 0] > 0], e[e[:, 0] < 0]
        if len(left) and len(right):
            mid = 0.5 * (left.mean(axis=0) + right.mean(axis=0))
            ear_top = float(0.5 * (left[:, 1].max() + right[:, 1].max()))
            ear_bottom = float(0.5 * (left[:, 1].min() + right[:, 1].min()))
        else:  # a model without ears: the jaw's ends stand in for them
            mid = 0.5 * (lm[0] + lm[16])
            ear_top, ear_bottom = float(mid[1]) + 25.0, float(mid[1]) - 25.0
        glabella = float(lm[[21, 22], 1].mean())
        trichion = glabella + (glabella - float(lm[33, 1]))
        o = float(mid[1])
        return cls(cranium_centre(model), mid, trichion - o, ear_top - o, ear_bottom - o)


def map_coordinates(frame: ZoneFrame, points_mm: np.ndarray) -> np.ndarray:
    """(N, 2) degrees: the scalp map's (X, Z) of points (N, 3) on the mean shape."""
    d = np.asarray(points_mm, np.float64) - frame.centre
    rho = np.degrees(np.arctan2(np.hypot(d[:, 0], d[:, 2]), d[:, 1]))
    az = np.arctan2(d[:, 0], d[:, 2])
    return np.stack([rho * np.sin(az), rho * np.cos(az)], axis=1)


def hairline_mm(frame: ZoneFrame, azimuth_deg: np.ndarray) -> np.ndarray:
    """The hairline's height above the ears' midpoint (mm) at each azimuth
    (degrees, about the ears' midpoint)."""
    a = np.abs(np.radians(azimuth_deg))
    to_ears = np.sin(np.minimum(a, np.pi / 2)) ** 2  # 0 at the face, 1 at the ears
    to_back = np.sin(np.maximum(a - np.pi / 2, 0.0)) ** 2  # 0 at the ears, 1 at the back
    f, s, b = frame.hairline_front_mm, frame.hairline_side_mm, frame.hairline_back_mm
    return np.where(a <= np.pi / 2, f + (s - f) * to_ears, s + (b - s) * to_back)


def zone_of(frame: ZoneFrame, points_mm: np.ndarray) -> np.ndarray:
    """(N,) int8: each point's index into `ZONES`, `NONE` off the hair-bearing
    scalp. Points on the mean shape, model mm."""
    pts = np.asarray(points_mm, np.float64)
    d = pts - frame.ears
    on = d[:, 1] >= hairline_mm(frame, np.degrees(np.arctan2(d[:, 0], d[:, 2])))
    xz = map_coordinates(frame, pts)
    x, z = xz[:, 0], xz[:, 1]
    out = np.full(len(pts), NONE, np.int8)
    out[on & (z >= FRONTAL_Z_DEG)] = 0
    out[on & (z < FRONTAL_Z_DEG) & (z >= VERTEX_Z_DEG)] = 1
    out[on & (z < VERTEX_Z_DEG) & (z >= OCCIPITAL_Z_DEG)] = 2
    out[on & (z < OCCIPITAL_Z_DEG)] = 5
    side = on & (np.abs(x) >= TEMPORAL_X_DEG)
    out[side & (z >= EAR_LINE_Z_DEG) & (x > 0)] = 3
    out[side & (z >= EAR_LINE_Z_DEG) & (x < 0)] = 4
    out[side & (z < EAR_LINE_Z_DEG)] = 5
    return out


def zones_of_model(model: MorphableModel, points_mm: np.ndarray | None = None) -> np.ndarray:
    """`zone_of` for points on the model's mean shape (default: its vertices)."""
    pts = model.mean if points_mm is None else points_mm
    return zone_of(ZoneFrame.of(model), pts)


def borders(labels: np.ndarray, on_head: np.ndarray) -> np.ndarray:
    """(H, W) bool: pixels of a label image (H, W) whose right or lower neighbour
    has another label (the zones' borders and the hairline), on the head only."""
    lab = np.asarray(labels)
    b = np.zeros(lab.shape, bool)
    both_x = on_head[:, 1:] & on_head[:, :-1]
    both_y = on_head[1:, :] & on_head[:-1, :]
    b[:, 1:] |= (lab[:, 1:] != lab[:, :-1]) & both_x
    b[1:, :] |= (lab[1:, :] != lab[:-1, :]) & both_y
    return b
