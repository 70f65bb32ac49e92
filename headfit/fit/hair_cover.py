"""Where hair covers the scalp: the vertices on which stage 2 must not pull the skin
head out to G.

G is what the cameras saw: hair where there is hair. Stage 1's S_front is the skin
head the face implies (its landmarks, and the model's prior for the rest). Where G
lies well outside S_front over a patch of scalp, that patch is hair: the skin is
somewhere between S_front and G, and G says only that it is not outside G. So on
those vertices stage 2 keeps only the terms that pull inwards (the surface pairs
and scalp features where the model is outside G), and the prior decides the rest.

1. From each scalp vertex of S_front (not the face, ears or neck) a ray goes out
   along its normal from `START_MM` inside; the first crossing of G is its offset
   (negative: G inside S_front). No crossing within `MAX_MM`: unknown.
2. The offsets are smoothed over the scalp (`SMOOTH` rounds, unknowns left out):
   a hair volume is a patch, a bump of G or a hole's rim is not.
3. A vertex is covered where the smoothed offset exceeds `min_mm`, a bound above
   the spread of S_front's own error on bald heads (docs/limits.md).

Model space, mm. `min_mm` = 0 turns this off (every vertex pulls both ways).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from headfit.core.geometry import Similarity, vertex_normals
from headfit.core.render import make_scene
from headfit.fit.hair_layer import neighbours, scalp_vertices
from headfit.models.model import MorphableModel

START_MM = 30.0  # rays start this far inside S_front: G inside it is found too
MAX_MM = 120.0
SMOOTH = 6


def covered_vertices(
    model: MorphableModel,
    s_front_mm: np.ndarray,
    T: Similarity,
    g_sfm: np.ndarray,
    g_faces: np.ndarray,
    min_mm: float,
) -> tuple[np.ndarray, dict[str, Any]]:
    """(V,) bool, the vertices hair covers (see module doc), and its record."""
    covered = np.zeros(len(s_front_mm), bool)
    record: dict[str, Any] = {"min_mm": min_mm}
    if min_mm <= 0:
        record["reason"] = "off (fit.hair_min_mm = 0): the whole scalp pulls both ways"
        return covered, record
    if not len(g_faces):
        record["reason"] = "G has no faces (a point set): the whole scalp pulls both ways"
        return covered, record
    scalp = scalp_vertices(model)
    idx = np.flatnonzero(scalp)
    n = vertex_normals(s_front_mm, model.faces)
    g_model = (np.asarray(g_sfm, np.float64) - T.t) @ T.R / T.s  # SfM -> model mm
    scene = make_scene(g_model, g_faces, threads=1)
    rays = np.concatenate([s_front_mm[idx] - START_MM * n[idx], n[idx]], axis=1)
    t = scene.cast(rays)["t_hit"].astype(np.float64) - START_MM
    offset = np.full(len(s_front_mm), np.nan)
    hit = np.isfinite(t) & (t <= MAX_MM)
    offset[idx[hit]] = t[hit]
    i, j = neighbours(model.faces, len(offset))
    on = scalp[i] & scalp[j]
    i, j = i[on], j[on]
    for _ in range(SMOOTH):
        known = np.isfinite(offset)
        acc = np.bincount(i, weights=np.where(known[j], offset[j], 0.0), minlength=len(offset))
        cnt = np.bincount(i, weights=known[j].astype(float), minlength=len(offset))
        mean = np.where(cnt > 0, acc / np.maximum(cnt, 1), np.nan)
        offset = np.where(known & np.isfinite(mean), 0.5 * offset + 0.5 * mean, offset)
    covered = scalp & np.isfinite(offset) & (offset > min_mm)
    known = np.isfinite(offset[idx])
    record.update(
        {
            "scalp_vertices": int(len(idx)),
            "share_seen": round(float(known.mean()), 4),
            "share_covered": round(float(covered[idx].mean()), 4),
            "offset_median_mm": round(float(np.median(offset[idx][known])), 3)
            if known.any()
            else None,
        }
    )
    return covered, record
