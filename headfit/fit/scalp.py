"""Adaptive scalp features (paper, stage 2): the upper head's outline.

In one frame, the model's scalp features are the vertices of the projected
`scalp_top` region that lie furthest left, up and right in the head's own image
axes (up = the projected model +y axis, so a tilted camera does not change which
points are chosen): the points of the model's outline whose normals are those
directions. Each is matched to G's silhouette in one of two ways:

- `normal_features` (the default, `fit.scalp_match: normal`): where the line
  through the model's point along its direction leaves the silhouette (holes inside
  the outline filled). The match is set by the model's point, so a feature
  measures the outline across it and nowhere else.
- `features` (`extreme`, the paper): the edge point of the silhouette that lies
  furthest in the same direction, among the edge pixels at or above the lowest
  projected `scalp_top` vertex (the upper head: above the ears, clear of the
  shoulders). On a flat or bumpy contour that point slides along the outline to
  its highest bump, which made stage 2 follow sub-pixel changes of G's masks
  (docs/limits.md).

`n_points` = 3 is the paper (left, top, right); an odd n > 3 adds directions
evenly spaced between them, a denser use of the same contour.

A direction whose match lies on the rim of a hole in G (mask value `RIM`, see
`headfit.recon.silhouettes`) gives no feature when rims are skipped: there the
silhouette is where G stops, not where the head does.

All points are frame pixels (top-left pixel centre at (0.5, 0.5)).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

BORDER_PX = 3  # silhouette edge this close to the frame's border is the frame, not G
RIM = 128  # = headfit.core.render.RIM (imported there with Open3D; fit stays light)


@dataclass
class ScalpFeatures:
    vertex: np.ndarray  # (M,) model vertex index of each feature
    model_px: np.ndarray  # (M, 2) where the model vertex projects
    image_px: np.ndarray  # (M, 2) the matching silhouette point
    direction: np.ndarray  # (M, 2) unit image direction of each feature


def directions(up: np.ndarray, n_points: int) -> np.ndarray:
    """(n, 2) unit image directions from the head's left through up to its right."""
    up = up / np.linalg.norm(up)
    right = np.array([-up[1], up[0]])  # image axes: y down, so this is up turned clockwise
    ang = np.linspace(-np.pi / 2, np.pi / 2, n_points)
    return np.cos(ang)[:, None] * up + np.sin(ang)[:, None] * right


def silhouette_edge(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(E, 2) pixel centres of the mask's boundary pixels, away from the frame border,
    and (E,) whether each is on a hole's rim."""
    m = (mask > 0).astype(np.uint8)
    edge = m & ~cv2.erode(m, np.ones((3, 3), np.uint8))
    h, w = m.shape
    edge[:BORDER_PX], edge[h - BORDER_PX :] = 0, 0
    edge[:, :BORDER_PX], edge[:, w - BORDER_PX :] = 0, 0
    v, u = np.nonzero(edge)
    return np.stack([u + 0.5, v + 0.5], axis=1).astype(np.float64), mask[v, u] == RIM


def _in_frame(q: np.ndarray, shape: tuple[int, ...]) -> bool:
    """Whether the point q (px) lies clear of the frame's border band."""
    h, w = shape[:2]
    lo = BORDER_PX + 1
    return bool(lo <= q[0] <= w - lo and lo <= q[1] <= h - lo)


def _pack(rows: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]) -> ScalpFeatures:
    """ScalpFeatures from (vertex, model_px, image_px, direction) rows."""
    if not rows:
        return ScalpFeatures(np.zeros(0, int), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2)))
    v, m, i, d = zip(*rows, strict=True)
    return ScalpFeatures(np.array(v), np.array(m), np.array(i), np.array(d))


def features(
    scalp_px: np.ndarray,
    scalp_vertices: np.ndarray,
    up: np.ndarray,
    mask: np.ndarray,
    n_points: int = 3,
    max_offset_px: float = np.inf,
    skip_rims: bool = True,
) -> ScalpFeatures:
    """Matched scalp features of one frame.

    `scalp_px` (S, 2): projections of the `scalp_top` vertices `scalp_vertices` (S,);
    `up` (2,): the head's up direction in the image; `mask`: G's silhouette. A
    direction whose silhouette extreme lies on the frame border, or further than
    `max_offset_px` from the model's, or (`skip_rims`) on the rim of a hole in G,
    is left out.
    """
    edge, on_rim = silhouette_edge(mask)
    dirs = directions(up, n_points)
    up_u = up / np.linalg.norm(up)
    keep = np.isfinite(scalp_px).all(axis=1)
    scalp_px, scalp_vertices = scalp_px[keep], scalp_vertices[keep]
    if len(edge) == 0 or len(scalp_px) == 0:
        return _pack([])
    level = float((scalp_px @ up_u).min())
    upper = edge @ up_u >= level
    band, band_rim = edge[upper], on_rim[upper]
    if len(band) == 0:
        return _pack([])
    rows = []
    for d in dirs:
        j = int(np.argmax(scalp_px @ d))
        proj = band @ d
        best = proj.max()
        # Sub-pixel: the mean of the edge pixels within half a pixel of the extreme.
        at = proj >= best - 0.5
        q = band[at].mean(axis=0)
        if skip_rims and band_rim[at].mean() > 0.5:
            continue
        if not _in_frame(q, mask.shape) or np.linalg.norm(q - scalp_px[j]) > max_offset_px:
            continue
        rows.append((int(scalp_vertices[j]), scalp_px[j], q, d))
    return _pack(rows)


def filled(mask: np.ndarray) -> np.ndarray:
    """The silhouette with the holes inside its outline filled (uint8 0/255): a hole
    seen through G is not the head's outline."""
    m = (mask > 0).astype(np.uint8)
    h, w = m.shape
    pad = np.zeros((h + 2, w + 2), np.uint8)
    pad[1:-1, 1:-1] = m
    seen = np.zeros((h + 4, w + 4), np.uint8)
    cv2.floodFill(pad, seen, (0, 0), 2)  # the background: reachable from outside
    return np.where(pad[1:-1, 1:-1] == 2, 0, 255).astype(np.uint8)


def crossing(mask: np.ndarray, origin: np.ndarray, d: np.ndarray, reach: float) -> float | None:
    """Signed distance t (px) from `origin` along the unit direction `d` to the
    nearest place where the line leaves the silhouette (inside behind, outside
    ahead), within `reach`; None where it does not leave it there.

    The mask is read bilinearly as 0/1 and the crossing is where that falls through
    0.5, which locates the outline to a fraction of a pixel.
    """
    h, w = mask.shape
    t = np.arange(-reach, reach + 0.25, 0.5)
    pts = origin[None] + t[:, None] * d[None]
    x, y = pts[:, 0] - 0.5, pts[:, 1] - 0.5  # pixel centres at +0.5
    ok = (x >= 0) & (y >= 0) & (x <= w - 1) & (y <= h - 1)
    x0 = np.clip(np.floor(x).astype(int), 0, w - 2)
    y0 = np.clip(np.floor(y).astype(int), 0, h - 2)
    fx, fy = np.clip(x - x0, 0, 1), np.clip(y - y0, 0, 1)

    def at(yy: np.ndarray, xx: np.ndarray) -> np.ndarray:
        return (mask[yy, xx] > 0).astype(np.float64)

    val = (
        at(y0, x0) * (1 - fx) * (1 - fy)
        + at(y0, x0 + 1) * fx * (1 - fy)
        + at(y0 + 1, x0) * (1 - fx) * fy
        + at(y0 + 1, x0 + 1) * fx * fy
    )
    val[~ok] = np.nan  # off the frame: no crossing there
    a, b = val[:-1], val[1:]
    leaving = (a >= 0.5) & (b < 0.5)
    if not leaving.any():
        return None
    k = np.nonzero(leaving)[0]
    tk = t[k] + 0.5 * (a[k] - 0.5) / (a[k] - b[k])
    return float(tk[np.argmin(np.abs(tk))])


def normal_features(
    scalp_px: np.ndarray,
    scalp_vertices: np.ndarray,
    up: np.ndarray,
    mask: np.ndarray,
    n_points: int = 13,
    max_offset_px: float = 50.0,
    skip_rims: bool = True,
    solid: np.ndarray | None = None,
) -> ScalpFeatures:
    """Scalp features matched along the model's outline normals.

    Per direction d, the model's extreme scalp vertex (the point of its outline
    whose normal is d) is matched to where the line through it along d leaves G's
    silhouette: the crossing nearest to it, within `max_offset_px`. `solid` is
    `filled(mask)` where the caller keeps it; other arguments and exclusions as
    `features`.
    """
    dirs = directions(up, n_points)
    keep = np.isfinite(scalp_px).all(axis=1)
    scalp_px, scalp_vertices = scalp_px[keep], scalp_vertices[keep]
    if len(scalp_px) == 0:
        return _pack([])
    solid = filled(mask) if solid is None else solid
    reach = min(float(max_offset_px), float(max(mask.shape)))
    rows = []
    for d in dirs:
        j = int(np.argmax(scalp_px @ d))
        t = crossing(solid, scalp_px[j], d, reach)
        if t is None:
            continue
        q = scalp_px[j] + t * d
        if not _in_frame(q, mask.shape):
            continue
        if skip_rims:
            u, v = (q - 0.5 * d).astype(int)  # the last pixel inside, just behind
            if mask[v, u] == RIM:
                continue
        rows.append((int(scalp_vertices[j]), scalp_px[j], q, d))
    return _pack(rows)
