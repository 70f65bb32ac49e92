"""A visual hull of the head's top, from the frames' outlines, to fill G's holes there.

A bald scalp is smooth skin seen from an orbit at head height only at grazing
angles: the plane sweep finds too little texture there, and the Poisson surface,
trimmed where no depth sample is near, keeps a hole at the top of the head. The
frames still show the head's outline against the room. Seen from all around, those
outlines bound the head: the visual hull (every point whose projection falls inside
the head's mask in the frames) holds the head, and its surface touches the head
wherever a frame's outline grazes it, which from an orbit around the head is all
over its top.

Here, in `views` frames evenly spread over the registered ones:
1. the mask of the trimmed Poisson surface is cast (Open3D ray casting through the
   SfM camera, lens included) and moved to the head's outline in the frame near the
   rims of its holes (`headfit.recon.segment.refine`, the same cut the silhouettes
   stage uses);
2. each mask's signed distance to its outline (px, positive inside), scaled by
   depth over focal length, gives each frame's distance (SfM units) of a point to
   the cone of that outline; the hull's field at a point is the (`outliers`+1)-th
   smallest of those over the frames that see it: a visual hull is the intersection
   of the cones, so one mask cut too small would carve the head; this many are
   outvoted. A frame whose cut was not trusted keeps G's mask, holes and all, and
   is left out;
3. the field's zero level on a grid of `step_voxels` fusion voxels, refined by a
   Newton step along its gradient, gives surface points with outward normals.

Only hull points that no depth sample explains are kept: further than the Poisson
trim distance from every sample (where a sample is near, the depth maps saw the
surface and are sharper than any outline) and with no surface within `under_voxels`
beneath them (the hull bridges concavities the depth maps saw, around an ear for
instance: the hull is far from every sample there, but above the surface, not over a
hole), above the head's centre along the up direction of the orbit (below it, chin,
neck and shoulders hide each other from an orbit at head height and the hull bulges
out), and seen by at least half the hull frames. Fewer than `min_points` of them are
strays, not a hole, and nothing is filled. They join the depth samples for a second
Poisson solve.

Frames and units: SfM space in, SfM space out; image quantities in pixels of the
hull frames (long side `max_side`), pixel centres at +0.5 as in COLMAP.
"""

from __future__ import annotations

import copy
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from headfit.core.cameras import Camera, camera_of, in_frame, project
from headfit.core.errors import HeadfitError, InputError
from headfit.core.log import get_logger
from headfit.recon.segment import NO_RIM, SilhouetteConfig, refine

log = get_logger()


@dataclass(frozen=True)
class HullConfig:
    """The visual hull's options (config keys `dense.hull_*`)."""

    fill: str = "image"  # image: fill G's top holes from the frames' outlines; none: off
    views: int = 24  # frames the hull is carved from, evenly spread
    max_side: int = 640  # their long side (px)
    # masks cut too small that the hull outvotes: each one more costs accuracy (the
    # hull's points lie 0.0 / 0.5 / 1.3 mm outside the bald benchmark heads with 0 / 1 / 2)
    outliers: int = 1
    step_voxels: float = 1.5  # grid step, in fusion voxels
    # a hull point with the surface this many fusion voxels beneath it bridges a
    # concavity (around an ear, behind a bun of hair) the depth maps saw: not a hole
    under_voxels: float = 20.0
    # fewer points than this are strays, not a hole (100 points cover about 10 x 10
    # voxels): G stays as the samples made it (the textured benchmark heads give 15-18)
    min_points: int = 100

    def __post_init__(self) -> None:
        if self.fill not in ("image", "none"):
            raise HeadfitError(f"dense: hull_fill must be image or none, not {self.fill!r}")
        if self.views < 4 or self.max_side < 64 or self.step_voxels <= 0:
            raise HeadfitError("dense: hull_views >= 4, hull_max_side >= 64, hull_step_voxels > 0")
        if not 0 <= self.outliers < self.views // 2:
            raise HeadfitError("dense: 0 <= hull_outliers < hull_views / 2")


@dataclass
class HullView:
    """One frame of the hull: its camera at the hull's size and the head's signed
    distance image (px, positive inside the head's mask)."""

    camera: Camera  # SfM space, intrinsics rescaled to the hull's size
    sdf: np.ndarray  # (H, W) float32 px


def up_direction(R: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Unit up vector (SfM space) of a capture around a head: the normal of the plane
    the camera centres (N, 3) spread in, turned towards the cameras' mean image up
    (-y of cam_from_world rotations R (N, 3, 3)). An orbit's plane is level even where
    photos are rolled by 90 degrees (portrait and landscape mixed), whose image up
    cancels around the head; without a plane (cameras on a line), the mean image up."""
    image_up = -R[:, 1, :].mean(axis=0)
    c = centres - centres.mean(axis=0)
    _, s, vt = np.linalg.svd(c, full_matrices=False)
    if len(s) == 3 and s[1] > 3 * s[2]:
        n = vt[2]
        return n if n @ image_up >= 0 else -n
    norm = np.linalg.norm(image_up)
    if norm == 0:
        raise HeadfitError("hull: no up direction (cameras on a line without an image up)")
    return image_up / norm


def signed_distance(mask: np.ndarray) -> np.ndarray:
    """(H, W) float32 distance in px to the mask's outline, positive inside. Pixels
    past the frame's border count as neither: a head cut by the border has no
    outline there."""
    m = (mask > 0).astype(np.uint8)
    inside = cv2.distanceTransform(m, cv2.DIST_L2, 5)
    outside = cv2.distanceTransform(1 - m, cv2.DIST_L2, 5)
    return (inside - outside).astype(np.float32)


def hull_field(
    points: np.ndarray, views: list[HullView], outliers: int
) -> tuple[np.ndarray, np.ndarray]:
    """The hull's field at SfM points (N, 3): the (`outliers`+1)-th smallest distance
    (SfM units, positive inside) to the frames' outline cones over the frames that
    see the point, and how many frames see it (N,)."""
    from scipy.ndimage import map_coordinates

    n = len(points)
    dist = np.full((len(views), n), np.inf, np.float32)
    for i, v in enumerate(views):
        uv, z = project(points, v.camera)
        seen = in_frame(uv, v.camera)
        d_px = map_coordinates(
            v.sdf, [uv[seen, 1] - 0.5, uv[seen, 0] - 0.5], order=1, mode="nearest"
        )
        dist[i, seen] = d_px * z[seen] / v.camera.focal
    count = np.isfinite(dist).sum(axis=0)
    k = min(outliers, len(views) - 1)
    field = np.partition(dist, k, axis=0)[k]
    return field, count


COARSE = 4  # the field is first sampled every COARSE grid steps


def hull_points(
    views: list[HullView], lo: np.ndarray, hi: np.ndarray, step: float, outliers: int
) -> tuple[np.ndarray, np.ndarray]:
    """Points (M, 3) on the hull's surface inside the box `lo`..`hi` (SfM space) and
    their outward unit normals (M, 3): the field's zero level on a grid of `step`,
    each grid point next to it moved there by a Newton step along the field's
    gradient. Only points that at least half the views see.

    The field is sampled every `COARSE` steps first and at full resolution only
    where it is within 2 * COARSE + 2 steps of zero: it changes by about one unit
    per unit moved (a distance to the cones), so further out it is clipped anyway.
    A box around a real head and its room then costs a shell, not a volume."""
    axes = [np.arange(a, b + step, step) for a, b in zip(lo, hi, strict=True)]
    shape = tuple(len(a) for a in axes)
    cidx = [np.arange(0, n, COARSE) for n in shape]
    cgrid = np.stack(
        np.meshgrid(*[a[i] for a, i in zip(axes, cidx, strict=True)], indexing="ij"), axis=-1
    )
    cfield, ccount = hull_field(cgrid.reshape(-1, 3), views, outliers)
    cfield = np.nan_to_num(cfield, posinf=np.inf).reshape(cgrid.shape[:3])
    ccount = ccount.reshape(cgrid.shape[:3])
    # every fine point's nearest coarse point
    near = np.ix_(
        *[
            np.minimum(np.round(np.arange(n) / COARSE).astype(int), len(i) - 1)
            for n, i in zip(shape, cidx, strict=True)
        ]
    )
    coarse = cfield[near]
    field = np.clip(coarse, -2 * step, 2 * step).astype(np.float64)
    count = ccount[near]
    todo = np.abs(coarse) <= (2 * COARSE + 2) * step
    idx = np.nonzero(todo)
    if len(idx[0]):
        pts = np.stack([axes[k][idx[k]] for k in range(3)], axis=1)
        f, c = hull_field(pts, views, outliers)
        field[idx] = np.clip(np.nan_to_num(f, posinf=2 * step), -2 * step, 2 * step)
        count[idx] = c
    seen = count >= len(views) / 2
    inside = field > 0
    crossing = np.zeros(shape, bool)  # a neighbour on the other side of the level
    for ax in range(3):
        a = [slice(None)] * 3
        b = [slice(None)] * 3
        a[ax], b[ax] = slice(0, -1), slice(1, None)
        diff = inside[tuple(a)] != inside[tuple(b)]
        crossing[tuple(a)] |= diff
        crossing[tuple(b)] |= diff
    g = np.stack(np.gradient(field, step), axis=-1)
    sel = crossing & seen & (np.abs(field) < 1.5 * step)
    gs, phi = g[sel], field[sel]
    gn = np.linalg.norm(gs, axis=1)
    ok = gn > 1e-6
    gs, phi, gn = gs[ok], phi[ok], gn[ok]
    where = np.nonzero(sel)
    base = np.stack([axes[k][where[k]] for k in range(3)], axis=1)[ok]
    pts = base - (phi / gn**2)[:, None] * gs
    return pts, -gs / gn[:, None]


def hull_views(
    rec,
    frames_dir: Path,
    scene,
    rim_tree,
    rim_radius: float,
    cfg: HullConfig,
    threads: int = 1,
) -> tuple[list[HullView], dict[str, Any]]:
    """The hull's frames: `cfg.views` registered frames evenly spread (by name), each
    with the head's signed distance image from the mesh's mask refined in the frame
    (frames on `threads` threads: each cut seeds its own RNG, so the views do not
    depend on the thread count)."""
    from headfit.core.render import mark_rims, silhouette

    images = [im for im in sorted(rec.images.values(), key=lambda i: i.name) if im.has_pose]
    if len(images) < cfg.views:
        picks = list(range(len(images)))
    else:
        picks = sorted({int(round(x)) for x in np.linspace(0, len(images) - 1, cfg.views)})
    seg = SilhouetteConfig()
    out: list[HullView] = []
    dropped: list[str] = []
    refined = 0

    def one(i: int):
        im = images[i]
        cam = rec.cameras[im.camera_id]
        scale = min(1.0, cfg.max_side / max(cam.width, cam.height))
        small = copy.copy(cam)  # the reconstruction's camera stays as it is
        w, h = round(cam.width * scale), round(cam.height * scale)
        small.rescale(w, h)
        frame = cv2.imread(str(frames_dir / im.name), cv2.IMREAD_COLOR)
        if frame is None:
            raise InputError(frames_dir / im.name, "frame missing or unreadable")
        if frame.shape[:2] != (cam.height, cam.width):
            raise InputError(frames_dir / im.name, "size differs from its SfM camera")
        frame = cv2.resize(frame, (w, h), interpolation=cv2.INTER_AREA)
        camera = camera_of(rec, im, small)
        mask = silhouette(scene, camera)
        mask = mark_rims(mask, scene, camera, rim_tree, rim_radius)
        head, figures = refine(frame, mask, seg)
        return im.name, camera, head, figures

    with ThreadPoolExecutor(max_workers=max(1, threads)) as pool:
        for name, camera, head, figures in pool.map(one, picks):
            if not figures["refined"] and figures["reason"] != NO_RIM:
                # G's own mask, holes and all (the cut was not trusted): too small at
                # the top by construction, it would carve the head the hull is to fill
                dropped.append(name)
                continue
            refined += bool(figures["refined"])
            out.append(HullView(camera, signed_distance(head)))
    return out, {"views": len(out), "refined_views": refined, "dropped_views": dropped}


def hull_samples(
    vertices: np.ndarray,
    faces: np.ndarray,
    samples: np.ndarray,
    rec,
    frames_dir: Path | str,
    centre: np.ndarray,
    voxel: float,
    gap: float,
    cfg: HullConfig,
    threads: int = 1,
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Hull points (M, 3) and outward unit normals (M, 3), SfM space, where the trimmed
    Poisson surface (`vertices`, `faces`) left the top of the head open: further than
    `gap` (SfM units) from every depth sample (`samples`, (N, 3)), above `centre` (the
    region of interest's centre) along the orbit's up direction. And figures."""
    from scipy.spatial import cKDTree

    from headfit.core.render import make_scene, open_boundary_vertices

    frames_dir = Path(frames_dir)
    stats: dict[str, Any] = {"fill": cfg.fill, "points": 0}
    if cfg.fill == "none" or not len(faces):
        return np.zeros((0, 3)), np.zeros((0, 3)), stats
    scene = make_scene(vertices, faces, threads)
    rim = open_boundary_vertices(faces)
    rim_tree = cKDTree(vertices[rim]) if len(rim) else None
    e = vertices[faces[:, 1]] - vertices[faces[:, 0]]
    rim_radius = 3.0 * float(np.median(np.linalg.norm(e, axis=1)))
    views, vstats = hull_views(rec, frames_dir, scene, rim_tree, rim_radius, cfg, threads)
    stats.update(vstats)
    if len(views) < max(4, 2 * cfg.outliers + 2):
        log.warning("dense: only %d frames with a trusted outline: no visual hull", len(views))
        return np.zeros((0, 3)), np.zeros((0, 3)), stats
    poses = [im.cam_from_world().matrix() for im in rec.images.values() if im.has_pose]
    Rs = np.array([p[:, :3] for p in poses])
    centres = np.array([-p[:, :3].T @ p[:, 3] for p in poses])
    up = up_direction(Rs, centres)
    stats["up"] = [round(float(x), 4) for x in up]

    # the grid: the mesh's upper part with room above it for the missing top
    above = vertices[(vertices - centre) @ up > 0]
    if len(above) < 10:
        return np.zeros((0, 3)), np.zeros((0, 3)), stats
    lo, hi = above.min(axis=0), above.max(axis=0)
    pad = 0.25 * float(np.max(hi - lo))
    pts, nrm = hull_points(views, lo - pad, hi + pad, cfg.step_voxels * voxel, cfg.outliers)
    # the points no depth sample explains, on the head's top
    keep = (pts - centre) @ up > 0
    if len(samples):
        d, _ = cKDTree(samples).query(pts, distance_upper_bound=gap)
        keep &= ~np.isfinite(d)
    pts, nrm = pts[keep], nrm[keep]
    if len(pts):
        rays = np.hstack([pts, -nrm]).astype(np.float32)
        hit = scene.cast(rays)["t_hit"]
        over = hit <= cfg.under_voxels * voxel
        stats["over_surface"] = int(over.sum())
        pts, nrm = pts[~over], nrm[~over]
    if len(pts) < cfg.min_points:
        stats["strays"] = int(len(pts))
        pts, nrm = pts[:0], nrm[:0]
    stats["points"] = int(len(pts))
    log.info(
        "dense: visual hull of %d frames (%d refined) adds %d points to the top",
        len(views),
        stats["refined_views"],
        len(pts),
    )
    return pts, nrm, stats
