"""Stage 2's surface term: G itself, not only its silhouettes, as 3D targets.

The paper's stage 2 reads G only through its silhouettes (scalp features at the
outline's extremes). Where G is a closed, accurate surface it also says where the
head is between those outlines: the back of the head seen from behind, a bun, the
underside of the chin. This term adds, at each shape solve, two-sided nearest-point
pairs between the model and G, in model space (mm), over the vertices it moves
(`vertex_ids`: the cranium, without the face, the ears, the neck and the vertices
near an ear; or, with `region="head"`, all but the neck and the ears' margin):

- model to G: each of those vertices and its nearest G point;
- G to model: each G point (thinned) and its nearest vertex of the whole head,
  kept where that vertex is one of those, so that a bulge of G that no vertex
  reaches yet (the bun) still pulls the model out to it.

Pairs further apart than `max_dist` (a share of the model's head width) are left
out: G's rod, shoulders, background fragments and holes' rims say nothing of the
head. G points below the model's chin are left out for the same reason.

On the vertices hair covers (`covered`, from `headfit.fit.hair_cover`) G is the
hair, not the skin: a pair is kept there only where the model lies outside G, so
it pulls the skin head in, never out to the hair.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from headfit.core.geometry import Similarity, vertex_normals
from headfit.models.model import MorphableModel

SURFACE_REGIONS = ("cranium", "head")
Anchor = tuple[np.ndarray, np.ndarray, float]  # vertex ids (A,), targets (A, 3) model mm, weight


@dataclass
class SurfaceTerm:
    """Two-sided nearest-point pairs between the model and G (see module doc)."""

    model: MorphableModel
    g_sfm: np.ndarray  # (N, 3) G's points, SfM frame, SfM units
    weight: float  # total weight, counted in landmark observations
    max_dist: float = 0.14  # x the head width of the current shape
    n_points: int = 20000  # G thinned to at most this many points
    region: str = "cranium"  # cranium (not face, ears, neck) | head (not neck)
    # Vertices this near an ear (mean shape) are left out too: G cannot tell the
    # ear's root from the skull, and pulled onto it the cranium narrowed there.
    ear_margin_mm: float = 15.0
    covered: np.ndarray | None = None  # (V,) bool: hair covers these (one-sided pairs)
    hair_min_mm: float = 8.0  # with `covered`: G further outside than this is hair anywhere

    def __post_init__(self) -> None:
        g = np.asarray(self.g_sfm, dtype=np.float64)
        if len(g) > self.n_points:
            # a fixed stride keeps the thinning deterministic and spread over G
            g = g[np.linspace(0, len(g) - 1, self.n_points).astype(int)]
        self.g_sfm = g
        self._tree = cKDTree(g)
        r = self.model.regions
        out = r["neck"] | (r["face"] | r["ears"] if self.region == "cranium" else False)
        if self.ear_margin_mm > 0:
            ear = cKDTree(self.model.mean[r["ears"]])
            out = out | (ear.query(self.model.mean)[0] < self.ear_margin_mm)
        self._in = ~out
        self._body = np.nonzero(self._in)[0]

    @property
    def vertex_ids(self) -> np.ndarray:
        """(V,) the vertices the term moves."""
        return self._body

    def anchors(self, alpha: np.ndarray, T: Similarity) -> list[Anchor]:
        """The pairs for the shape solve at (alpha, T): model-to-G, then G-to-model,
        each with half the weight (none where no pair is within reach)."""
        if self.weight <= 0:
            return []
        verts = self.model.shape(alpha)  # model space, mm
        width = float(np.ptp(verts[:, 0]))
        reach = self.max_dist * width
        g = (self.g_sfm - T.t) @ T.R / T.s  # G in model space, mm
        chin_y = float(self.model.landmarks(verts)[8][1])
        body = self._body
        d, j = self._tree.query(T.apply(verts[body]))
        d = d / T.s
        near = d < reach
        hair = self.covered
        normals = vertex_normals(verts, self.model.faces) if hair is not None else None
        if hair is not None:
            # under hair, only a model vertex outside G (G behind its normal) pulls
            gap, behind = _gap(g[j] - verts[body], normals[body])
            near &= (~hair[body] | behind) & (gap < self.hair_min_mm)
        out: list[Anchor] = []
        if near.any():
            out.append((body[near], g[j[near]], 0.5 * self.weight))
        keep = g[:, 1] > chin_y
        # nearest over every vertex: a G point nearest the face, an ear or the neck
        # is theirs, and says nothing of the region's shape
        d2, i2 = cKDTree(verts).query(g[keep])
        near2 = (d2 < reach) & self._in[i2]
        if hair is not None:
            gap2, behind2 = _gap(g[keep] - verts[i2], normals[i2])
            near2 &= (~hair[i2] | behind2) & (gap2 < self.hair_min_mm)
        if near2.any():
            out.append((i2[near2], g[keep][near2], 0.5 * self.weight))
        return out


def _gap(d: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For offsets d (N, 3) from vertices with normals n (N, 3): the offset along the
    normal (mm, > 0: G outside) and whether G lies behind the vertex, within 45
    degrees of its inward normal: a nearest point off to the side (the hairline's
    skin seen from under the hair) says nothing of whether the vertex is outside G."""
    along = (d * n).sum(axis=1)
    across = np.linalg.norm(d - along[:, None] * n, axis=1)
    return along, (along < 0) & (across < -along)
