"""Head measures on a mesh in model space (mm, y up, +z out of the face, x = 0 the
mid-sagittal plane): maximum breadth, glabella-opisthocranion length, and height
from the vertex (top of the head) to the menton (landmark 8)."""

from __future__ import annotations

import numpy as np

from headfit.models.model import MorphableModel


def midsagittal_profile(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Points (N, 3) where the surface crosses the plane x = 0."""
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    segs = trimesh.intersections.mesh_plane(mesh, plane_normal=[1, 0, 0], plane_origin=[0, 0, 0])
    if len(segs) == 0:
        raise ValueError("the mesh does not cross the mid-sagittal plane x = 0")
    return segs.reshape(-1, 3)


def head_measures(model: MorphableModel, vertices: np.ndarray | None = None) -> dict[str, float]:
    """Breadth, length and height (mm) of a head with the model's topology."""
    v = model.mean if vertices is None else vertices
    lm = model.landmarks(v)
    cranium = ~model.regions["ears"] & ~model.regions["neck"]
    breadth = float(v[cranium, 0].max() - v[cranium, 0].min())
    profile = midsagittal_profile(v, model.faces)
    # Glabella: the most forward point of the profile between the nasion (27) and
    # a little above the brows.
    y_lo, y_hi = lm[27, 1], lm[17:27, 1].max() + 15.0
    band = profile[(profile[:, 1] >= y_lo) & (profile[:, 1] <= y_hi)]
    glabella = band[band[:, 2].argmax()]
    # Opisthocranion: the profile point farthest from the glabella, above the ears.
    upper = profile[profile[:, 1] > lm[27, 1] - 60.0]
    dist = np.linalg.norm(upper - glabella, axis=1)
    back = upper[dist.argmax()]
    top = v[cranium][v[cranium, 1].argmax()]
    height = float(top[1] - lm[8, 1])
    return {
        "breadth_mm": breadth,
        "length_mm": float(dist.max()),
        "height_mm": height,
        "glabella": glabella.tolist(),
        "opisthocranion": back.tolist(),
        "vertex": top.tolist(),
        "menton": lm[8].tolist(),
    }
