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
   the spread of S_front's own error on bald heads (docs/limits.md);
4. or, given the frames, where the colour of its G point (the outermost crossing:
   what the cameras see) is hair's against the face's skin
   (`headfit.fit.hair_colour`), the share of hair among its neighbours smoothed
   the same way: hair too thin for the geometry to tell from S_front's error.

Model space, mm. `min_mm` = 0 turns this off, colour included (every vertex pulls
both ways).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from headfit.core.cameras import Camera
from headfit.core.geometry import Similarity, vertex_normals
from headfit.core.render import Scene, make_scene
from headfit.fit.hair_colour import hair_by_colour, point_colours
from headfit.fit.hair_layer import neighbours, normal_crossings, scalp_vertices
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
    frames: tuple[Sequence[Camera], Sequence[Path]] | None = None,
    colour_k: float = 0.0,
) -> tuple[np.ndarray, dict[str, Any]]:
    """(V,) bool, the vertices hair covers (see module doc), and its record. With
    `frames` (views and their images) and `colour_k` > 0, a scalp vertex whose G
    point has hair's colour against the face's skin is covered too, however thin
    the hair (`headfit.fit.hair_colour`)."""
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
    t, t_last = normal_crossings(scene, s_front_mm[idx], n[idx], START_MM, MAX_MM)
    offset = np.full(len(s_front_mm), np.nan)
    hit = np.isfinite(t) & (t <= MAX_MM)
    offset[idx[hit]] = t[hit]
    i, j = neighbours(model.faces, len(offset))
    on = scalp[i] & scalp[j]
    offset = _smooth(offset, i[on], j[on], SMOOTH)
    covered = scalp & np.isfinite(offset) & (offset > min_mm)
    if frames is not None and colour_k > 0:
        by_colour, colour_record = _colour_cover(
            model, s_front_mm, T, g_sfm, g_faces, scene, idx, t_last, n, frames, colour_k
        )
        record["colour"] = colour_record
        record["share_covered_by_geometry"] = round(float(covered[idx].mean()), 4)
        covered |= by_colour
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


def _colour_cover(
    model: MorphableModel,
    s_front_mm: np.ndarray,
    T: Similarity,
    g_sfm: np.ndarray,
    g_faces: np.ndarray,
    scene_mm: Scene,
    idx: np.ndarray,
    t_last: np.ndarray,
    n: np.ndarray,
    frames: tuple[Sequence[Camera], Sequence[Path]],
    k: float,
) -> tuple[np.ndarray, dict[str, Any]]:
    """(V,) bool: scalp vertices (`idx`, their last crossings of G `t_last`) whose G
    point (the outermost crossing along the normal: what the cameras see) has hair's
    colour, smoothed over the scalp."""
    face = np.flatnonzero(model.regions["face"])
    ids = np.concatenate([idx, face])
    _, t_face = normal_crossings(scene_mm, s_front_mm[face], n[face], START_MM, MAX_MM)
    t = np.concatenate([t_last, t_face])
    ok = np.isfinite(t) & (t > -START_MM)
    p_mm = s_front_mm[ids] + t[:, None] * n[ids]
    scene = make_scene(np.asarray(g_sfm, np.float64), g_faces, threads=1)
    rgb = np.full((len(ids), 3), np.nan)
    colour, _ = point_colours(T.apply(p_mm[ok]), n[ids][ok] @ T.R.T, *frames, scene)
    rgb[ok] = colour
    hair, record = hair_by_colour(rgb[: len(idx)], rgb[len(idx) :], k)
    # a patch, not a speck: the share of hair among each vertex's seen neighbours
    value = np.full(len(s_front_mm), np.nan)
    seen = np.isfinite(rgb[: len(idx)]).all(axis=1)
    value[idx[seen]] = hair[seen].astype(float)
    scalp = scalp_vertices(model)
    i, j = neighbours(model.faces, len(value))
    on = scalp[i] & scalp[j]
    value = _smooth(value, i[on], j[on], SMOOTH)
    out = np.zeros(len(s_front_mm), bool)
    out[idx] = np.nan_to_num(value[idx], nan=0.0) > 0.5
    record["share_covered"] = round(float(out[idx].mean()), 4)
    return out, record


def _smooth(value: np.ndarray, i: np.ndarray, j: np.ndarray, rounds: int) -> np.ndarray:
    """Averaging with the neighbours (edges i -> j), unknowns (NaN) left out."""
    for _ in range(rounds):
        known = np.isfinite(value)
        acc = np.bincount(i, weights=np.where(known[j], value[j], 0.0), minlength=len(value))
        cnt = np.bincount(i, weights=known[j].astype(float), minlength=len(value))
        mean = np.where(cnt > 0, acc / np.maximum(cnt, 1), np.nan)
        value = np.where(known & np.isfinite(mean), 0.5 * value + 0.5 * mean, value)
    return value
