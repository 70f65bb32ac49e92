"""The hair layer: S_outer, the head's outer surface over S_final.

S_final is the model's skin head. Where hair covers the scalp, G (what the cameras
saw) lies outside it by the hair's thickness. S_outer is S_final pushed out along
its own normals by smooth, non-negative offsets over the scalp (zero on the face,
the ears and the neck), on the same fixed topology, so that texture and visit
comparison can work on it:

1. from each scalp vertex of S_final a ray goes out along its normal; the last
   crossing of G within `hair_max_mm` is that vertex's raw offset (none: unknown;
   near an ear, the first: the ear lies along the normal there);
2. isolated offsets that disagree with their neighbours are cut back (each offset
   at most `hair_spike` times the median of its ring, plus 2 mm): a ray that
   slipped past the hair's edge onto the shoulders is not hair; a vertex whose ray
   met no G (a hole in G) takes the mean of its neighbours, ring by ring;
3. the offsets are smoothed over the scalp (`hair_smooth` rounds of averaging with
   the scalp's neighbours; the face, ears and neck stay at zero).

Model space, mm. A G with no scalp (fewer than `MIN_SCALP_SHARE` of the scalp's
vertices see G at all) gets no layer, and the record says so.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from headfit.core.geometry import Similarity, vertex_normals
from headfit.core.render import Scene, make_scene
from headfit.models.model import MorphableModel

MIN_SCALP_SHARE = 0.2  # of the scalp's vertices whose ray meets G (bald heads included)
EAR_MARGIN_MM = 15.0  # no last crossing this near an ear: the ear lies along the normal
FILL_ROUNDS = 10  # rings over which a vertex without a crossing is filled
START_MM = 1.0  # rays start this far inside S_final: G a little inside the skin still counts


def neighbours(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Directed edges (i, j) of the mesh, both ways, each once."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    return np.concatenate([e[:, 0], e[:, 1]]), np.concatenate([e[:, 1], e[:, 0]])


def normal_crossings(
    scene: Scene, points: np.ndarray, normals: np.ndarray, start_mm: float, max_mm: float
) -> tuple[np.ndarray, np.ndarray]:
    """Along each normal line through points (N, 3) with unit normals (N, 3), the
    offsets (N,) of G's first crossing out from `start_mm` inside the point, and of
    its last crossing within `max_mm` out (cast back from there); inf / -inf where
    the line meets no G. One frame and unit, the scene's."""
    out = np.concatenate([points - start_mm * normals, normals], axis=1)
    first = scene.cast(out)["t_hit"].astype(np.float64) - start_mm
    back = np.concatenate([points + max_mm * normals, -normals], axis=1)
    last = max_mm - scene.cast(back)["t_hit"].astype(np.float64)
    return first, last


def near_ear(model: MorphableModel, margin_mm: float = EAR_MARGIN_MM) -> np.ndarray:
    """(V,) bool: vertices within `margin_mm` of an ear (mean shape): along their
    normals the ear itself lies outside the skull."""
    from scipy.spatial import cKDTree

    ears = cKDTree(model.mean[model.regions["ears"]])
    return ears.query(model.mean)[0] < margin_mm


def scalp_parts(model: MorphableModel) -> dict[str, np.ndarray]:
    """(V,) bool masks of the scalp's parts, on the mean shape: `top` (the model's
    scalp_top region), `back` (the rest behind the ears) and `sides` (the rest)."""
    scalp = scalp_vertices(model)
    top = model.regions["scalp_top"] & scalp
    ear_z = float(model.landmarks(model.mean)[[0, 16], 2].mean())
    back = scalp & ~top & (model.mean[:, 2] < ear_z - 20.0)
    return {"top": top, "sides": scalp & ~top & ~back, "back": back}


def scalp_vertices(model: MorphableModel) -> np.ndarray:
    """(V,) bool: where the layer may leave S_final (not the face, ears or neck)."""
    r = model.regions
    return ~(r["face"] | r["ears"] | r["neck"])


def hair_offsets(
    model: MorphableModel,
    s_final_mm: np.ndarray,
    T: Similarity,
    g_sfm: np.ndarray,
    g_faces: np.ndarray,
    max_mm: float,
    smooth: int,
    spike: float,
) -> tuple[np.ndarray, dict[str, Any]]:
    """Offsets (V,) mm of S_outer over S_final (model space) and the record of how
    they were found; all zero where G has no scalp."""
    scalp = scalp_vertices(model)
    if not len(g_faces):
        return np.zeros(len(s_final_mm)), {
            "layer": False,
            "reason": "G has no faces (a point set): no hair layer",
        }
    n = vertex_normals(s_final_mm, model.faces)
    g_model = (np.asarray(g_sfm, np.float64) - T.t) @ T.R / T.s  # SfM -> model mm
    scene = make_scene(g_model, g_faces, threads=1)
    idx = np.flatnonzero(scalp)
    # G may hold surfaces inside a hair volume (depth noise in thick, fair hair),
    # where the first crossing would stop: the last within reach is the outer one
    t, t_out = normal_crossings(scene, s_final_mm[idx], n[idx], START_MM, max_mm)
    hit = np.isfinite(t) & (t <= max_mm)
    outer = hit & np.isfinite(t_out) & (t_out > t) & ~near_ear(model)[idx]
    t = np.where(outer, t_out, t)
    record: dict[str, Any] = {
        "scalp_vertices": int(len(idx)),
        "scalp_share_meeting_G": round(float(hit.mean()), 4),
        "max_mm": max_mm,
        "smooth": smooth,
    }
    offsets = np.zeros(len(s_final_mm))
    if hit.mean() < MIN_SCALP_SHARE:
        record["layer"] = False
        record["reason"] = (
            f"G has no scalp over S_final: {hit.mean():.0%} of the scalp's normals meet it "
            f"within {max_mm:g} mm (a fragment of the head?): no hair layer"
        )
        return offsets, record
    # a scalp vertex whose ray met no G (a hole in G, thin fair hair) is unknown,
    # not bald: it is filled from its neighbours below, never left at zero
    offsets[idx] = np.nan
    offsets[idx[hit]] = np.maximum(t[hit], 0.0)
    i, j = neighbours(model.faces, len(offsets))
    # 2: spikes, against the median of each vertex's ring
    ring = [[] for _ in range(len(offsets))]
    for a, b in zip(i, j, strict=True):
        ring[a].append(b)
    known = np.isfinite(offsets)
    med = np.array([np.median(offsets[r][known[r]]) if known[r].any() else np.nan for r in ring])
    cap = spike * np.nan_to_num(med, nan=0.0) + 2.0
    record["spikes_cut"] = int((known & (offsets > cap)).sum())
    offsets = np.where(known, np.minimum(offsets, cap), np.nan)
    # the unknowns, from their known neighbours, a ring at a time
    on_scalp = scalp[i] & scalp[j]
    for _ in range(FILL_ROUNDS):
        unknown = ~np.isfinite(offsets)
        if not unknown[idx].any():
            break
        fin = np.isfinite(offsets[j]) & on_scalp
        acc = np.bincount(i[fin], weights=offsets[j[fin]], minlength=len(offsets))
        cnt = np.bincount(i[fin], minlength=len(offsets))
        offsets = np.where(unknown & (cnt > 0), acc / np.maximum(cnt, 1), offsets)
    record["filled"] = int((~hit).sum() - (~np.isfinite(offsets[idx])).sum())
    offsets = np.nan_to_num(offsets, nan=0.0)
    # 3: smooth over the scalp's own vertices (the face's zeros do not leak in: hair
    # may end thick at the hairline, as a fringe does), the face, ears and neck at zero
    on = scalp[j]
    deg = np.bincount(i[on], minlength=len(offsets)).astype(float)
    for _ in range(smooth):
        acc = np.bincount(i[on], weights=offsets[j[on]], minlength=len(offsets))
        mean = np.where(deg > 0, acc / np.maximum(deg, 1), offsets)
        offsets = np.where(scalp, 0.5 * offsets + 0.5 * mean, 0.0)
    offsets = np.clip(offsets, 0.0, max_mm)
    covered = offsets[idx] > 1.0
    record["by_part"] = {
        part: {
            "thickness_mean_mm": round(float(offsets[on].mean()), 3),
            "thickness_max_mm": round(float(offsets[on].max()), 3),
        }
        for part, on in scalp_parts(model).items()
        if on.any()
    }
    record.update(
        {
            "layer": True,
            "thickness_mean_mm": round(float(offsets[idx].mean()), 3),
            "thickness_max_mm": round(float(offsets.max()), 3),
            "thickness_covered_mean_mm": round(float(offsets[idx][covered].mean()), 3)
            if covered.any()
            else 0.0,
            "share_over_1mm": round(float(covered.mean()), 4),
        }
    )
    return offsets, record


def outer_surface(s_final_mm: np.ndarray, faces: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """S_outer (V, 3) model mm: S_final out along its normals by `offsets`."""
    return s_final_mm + vertex_normals(s_final_mm, faces) * offsets[:, None]
