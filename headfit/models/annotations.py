"""Anthropometric annotations: what a clinician measures by hand in two frames.

File format (JSON), one per video:

    {
      "schema_version": 1,
      "measurements": [
        {"view": "portrait", "source_index": 12,
         "points": {"vertex": [u, v], "menton": [u, v], "left": [u, v], "right": [u, v]}},
        {"view": "lateral", "source_index": 70,
         "points": {"vertex": [u, v], "menton": [u, v],
                    "glabella": [u, v], "opisthocranion": [u, v]}}
      ]
    }

- `source_index`: the frame of the video (0-based), as `frames.json` lists it.
- points in pixels of that frame (upright, full size; the centre of the top-left
  pixel is (0.5, 0.5)): `vertex` the top of the head, `menton` the lowest point of
  the chin, `left`/`right` the widest points of the head above the ears (eurion) in
  the portrait (frontal) frame, `glabella` (between the brows) and `opisthocranion`
  (the back of the head) in the lateral (profile) frame.
- Ratios: portrait height/width = (v_menton - v_vertex) / (u_right - u_left);
  lateral height/length = (v_menton - v_vertex) / |glabella - opisthocranion|.
  Height and breadth are projective, as an anthropometer takes them: height along
  the upright frame's vertical, breadth along its horizontal. The head length is
  the caliper's straight distance. Each is then a continuous function of the head's
  outline: the top-most point of a flat-topped head can jump sideways under a
  fraction of a degree of pitch, and a straight vertex-menton distance would jump
  with it (up to 2 points of ratio error on the benchmark heads).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from headfit.core import atomic
from headfit.core.errors import InputError

VIEWS = {
    "portrait": ("vertex", "menton", "left", "right"),
    "lateral": ("vertex", "menton", "glabella", "opisthocranion"),
}


def ratios(measurements: list[dict[str, Any]]) -> dict[str, float]:
    """`portrait_height_width` and `lateral_height_length` from measured points."""
    out = {}
    for m in measurements:
        p = {k: np.asarray(v, dtype=float) for k, v in m["points"].items()}
        height = abs(p["menton"][1] - p["vertex"][1])  # along the frame's vertical (px)
        if m["view"] == "portrait":
            breadth = abs(p["right"][0] - p["left"][0])  # along its horizontal
            out["portrait_height_width"] = float(height / breadth)
        else:
            out["lateral_height_length"] = float(
                height / np.linalg.norm(p["glabella"] - p["opisthocranion"])
            )
    return out


def read_annotations(path: Path | str) -> dict[str, Any]:
    """Read and check an annotation file; errors name the file and the entry."""
    path = Path(path)
    rec = atomic.read_json(path)
    ms = rec.get("measurements")
    if not isinstance(ms, list) or not ms:
        raise InputError(path, "no 'measurements' list")
    for i, m in enumerate(ms):
        view = m.get("view")
        if view not in VIEWS:
            raise InputError(
                path, f"measurement {i}: view must be one of {sorted(VIEWS)}, got {view!r}"
            )
        if not isinstance(m.get("source_index"), int) or m["source_index"] < 0:
            raise InputError(path, f"measurement {i}: 'source_index' must be a frame number >= 0")
        pts = m.get("points", {})
        for name in VIEWS[view]:
            xy = pts.get(name)
            if not (
                isinstance(xy, list)
                and len(xy) == 2
                and all(isinstance(c, (int, float)) for c in xy)
            ):
                raise InputError(
                    path, f"measurement {i} ({view}): point {name!r} must be [u, v] in pixels"
                )
    return rec


def measure_points_3d(model, vertices: np.ndarray) -> dict[str, np.ndarray]:
    """The anatomical points of `VIEWS` on a head (model space, mm)."""
    from headfit.models.measures import head_measures

    m = head_measures(model, vertices)
    cranium = ~model.regions["ears"] & ~model.regions["neck"]
    cv = vertices[cranium]
    return {
        "vertex": np.array(m["vertex"]),
        "menton": np.array(m["menton"]),
        "glabella": np.array(m["glabella"]),
        "opisthocranion": np.array(m["opisthocranion"]),
        # image-left is the subject's right (-x)
        "left": cv[cv[:, 0].argmin()],
        "right": cv[cv[:, 0].argmax()],
    }


def image_points(model, vertices: np.ndarray, project, view: str) -> dict[str, list[float]]:
    """The points a clinician marks in one frame, measured on a mesh (model space, mm).

    `project` maps (N, 3) model-space points to (N, 2) pixels of that frame. As in
    the clinic, the outline points are image extremes of the projected head (the
    cranium: ears and neck excluded), so they do not depend on how the head's own
    axes are tilted: `vertex` the top-most point, `left`/`right` the widest
    points (ears excluded), `opisthocranion` the point farthest from the glabella;
    `menton` (landmark 8) and `glabella` are anatomical points projected.
    """
    from headfit.models.measures import head_measures

    hm = head_measures(model, vertices)
    cranium = ~model.regions["ears"] & ~model.regions["neck"]
    px = project(vertices[cranium])
    ok = np.isfinite(px).all(axis=1)
    px = px[ok]
    menton = project(np.asarray(hm["menton"])[None])[0]
    out = {"vertex": px[px[:, 1].argmin()], "menton": menton}
    if view == "portrait":
        # The cranium without ears: its widest points are the eurion, above the ears
        # (the cheeks and jaw are narrower).
        out["left"] = px[px[:, 0].argmin()]
        out["right"] = px[px[:, 0].argmax()]
    else:
        glabella = project(np.asarray(hm["glabella"])[None])[0]
        out["glabella"] = glabella
        out["opisthocranion"] = px[np.linalg.norm(px - glabella, axis=1).argmax()]
    return {k: [round(float(v[0]), 2), round(float(v[1]), 2)] for k, v in out.items()}


def annotation_from_truth(
    model, vertices: np.ndarray, cams: list, yaw_deg: np.ndarray, elevation_deg: np.ndarray
) -> dict[str, Any]:
    """The annotation a clinician would make on a synthetic video, from the truth:
    the frames nearest to yaw 0 and yaw +-90 at low elevation, with the anatomical
    points projected by the true cameras."""
    cost0 = np.abs(yaw_deg) + 0.5 * np.abs(elevation_deg)
    cost90 = np.abs(np.abs(yaw_deg) - 90) + 0.5 * np.abs(elevation_deg)
    ms = []
    for view, idx in (("portrait", int(cost0.argmin())), ("lateral", int(cost90.argmin()))):
        cam = cams[idx]
        pts = image_points(model, vertices, lambda p, c=cam: c.project(p)[0], view)
        ms.append(
            {
                "view": view,
                "source_index": idx,
                "points": pts,
                "yaw_deg": round(float(yaw_deg[idx]), 2),
            }
        )
    ann = {"schema_version": 1, "measurements": ms, "source": "synthetic truth"}
    truth = ratios(ms)
    from headfit.models.measures import head_measures

    hm = head_measures(model, vertices)
    truth["height_breadth_3d"] = hm["height_mm"] / hm["breadth_mm"]
    truth["height_length_3d"] = hm["height_mm"] / hm["length_mm"]
    return {"annotation": ann, "truth_ratios": truth}
