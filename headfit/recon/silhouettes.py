"""Silhouettes: the mask of G at full frame resolution, in the frames stage 2 fits
(the all-pose sample, about 24 frames) or, without a sample, in every registered frame.

Ray casting with Open3D (no OpenGL). Casting every pixel of a 1080p frame is
2 million rays; instead the mask is cast at half resolution, upsampled, and only
the pixels within two pixels of its edge are re-cast at full resolution, which
gives the same mask as a full cast wherever G is larger than a coarse pixel.
Rays go through the SfM camera including its lens distortion (pixel centres at
+0.5, COLMAP's convention), so masks line up with the original frames.

An edge pixel of a mask is the rim of a hole in G, not the head's outline, where
its ray meets G within `RIM_EDGES` median edge lengths of an open boundary of G:
such pixels have the value 128 (`RIM`) instead of 255 (with `fit.scalp_rims:
skip`, stage 2 takes no scalp feature there).

Where G's surface came from the dense stage's visual hull (`headfit.recon.hull`,
its points in `dense/hull.ply`), `hull_surface` decides: `rims` (the default) keeps
the hull's surface and marks its edge pixels as rims, so the frame's outline
decides there; `drop` casts G without the hull's faces, so the masks are those of
the depth samples' surface and the frame's outline decides at its holes' rims;
`keep` takes the hull's outline as G's (it errs outward: a visual hull holds the
head).

With `refine: image` (the default, `headfit.recon.segment`) each mask is then moved
to the head's outline in the frame itself, within a band around the rims of G's
holes (elsewhere G's mask stands): an edge pixel stays a rim only where the refined
outline still runs along G's rim.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from headfit.core.atomic import atomic_dir, read_json, write_json
from headfit.core.cameras import camera_of
from headfit.core.errors import HeadfitError, InputError
from headfit.core.log import Progress, get_logger
from headfit.core.meshio import read_mesh, read_points
from headfit.core.render import RIM, make_scene, mark_rims, open_boundary_vertices, silhouette
from headfit.recon.segment import NO_RIM, SilhouetteConfig, refine

log = get_logger()
RIM_EDGES = 3.0


def sampled_frames(allpose_json: Path | str) -> list[str]:
    """The frames of the all-pose sample (`fit/allpose.json`), the only ones stage 2
    reads a silhouette of."""
    rec = read_json(allpose_json)
    if "sampled" not in rec:
        raise InputError(allpose_json, "all-pose sample: no 'sampled' frames")
    return [s["file"] for s in rec["sampled"]]


def run(
    mesh_path: Path | str,
    sfm_dir: Path | str,
    out_dir: Path | str,
    threads: int = 1,
    frames: list[str] | None = None,
    cfg: SilhouetteConfig | None = None,
    frames_dir: Path | str | None = None,
    hull_points: Path | str | None = None,
) -> dict:
    """Write `silhouettes/NNNN.png` for each of `frames` that SfM registered (every
    registered frame when `frames` is None), and a summary. `refine: image` reads the
    frames from `frames_dir` (default: the `frames/` folder beside `sfm_dir`). Edge
    pixels on G's surface near `hull_points` (SfM space PLY, the dense stage's
    `hull.ply`) are rims too."""
    from scipy.spatial import cKDTree

    from headfit.core.cameras import load_model

    out_dir = Path(out_dir)
    cfg = cfg or SilhouetteConfig()
    frames_dir = Path(frames_dir) if frames_dir else Path(sfm_dir).parent / "frames"
    verts, faces = read_mesh(mesh_path)
    rec = load_model(sfm_dir)
    hull_pts = read_points(hull_points) if hull_points is not None else np.zeros((0, 3))
    n_faces = len(faces)
    if cfg.hull_surface == "drop":
        faces = without_hull(verts, faces, hull_pts)
        if n_faces and not len(faces):
            raise HeadfitError(
                f"{mesh_path}: every face lies near a point of {hull_points}, so "
                "hull_surface: drop leaves no surface to cast; use rims or keep"
            )
    scene = make_scene(verts, faces, threads)
    rim_pts = verts[open_boundary_vertices(faces)]
    if cfg.hull_surface == "rims" and len(hull_pts):
        # where G's surface comes from the visual hull, its outline is no better than
        # the outlines the hull was carved from: the frame's decides
        rim_pts = np.vstack([rim_pts, hull_pts])
    rim_tree = cKDTree(rim_pts) if len(rim_pts) else None
    e = verts[faces[:, 1]] - verts[faces[:, 0]]
    radius = RIM_EDGES * float(np.median(np.linalg.norm(e, axis=1))) if len(faces) else 0.0
    rims: dict[str, int] = {}
    refined: dict[str, dict] = {}
    t0 = time.perf_counter()
    coverage: dict[str, Any] = {}
    images = [im for im in sorted(rec.images.values(), key=lambda i: i.name) if im.has_pose]
    if frames is not None:
        wanted = set(frames)
        images = [im for im in images if im.name in wanted]
        if not images:
            raise HeadfitError(f"{sfm_dir}: none of the {len(wanted)} sampled frames is registered")
    if cfg.refine == "image" and not frames_dir.is_dir():
        raise InputError(frames_dir, "no frames folder here: refine: image reads the frames")
    progress = Progress("silhouettes", len(images))

    def one(im) -> tuple[np.ndarray, dict | None]:
        camera = camera_of(rec, im)
        mask = silhouette(scene, camera)
        mask = mark_rims(mask, scene, camera, rim_tree, radius)
        if cfg.refine == "image":
            return _refined(mask, frames_dir / im.name, cfg)
        return mask, None

    # frames on `threads` threads: the cut seeds its own RNG per frame (OpenCV's is
    # per thread), and the masks are written in frame order, so they do not depend
    # on the thread count
    with atomic_dir(out_dir) as tmp, ThreadPoolExecutor(max_workers=max(1, threads)) as pool:
        for im, (mask, figures) in zip(images, pool.map(one, images), strict=True):
            if figures is not None:
                refined[im.name] = figures
            if not cv2.imwrite(str(tmp / (Path(im.name).stem + ".png")), mask):
                raise HeadfitError(f"could not write the silhouette of {im.name}")
            coverage[im.name] = round(float((mask > 0).mean()), 5)
            rims[im.name] = int((mask == RIM).sum())
            progress.step()
        write_json(
            tmp / "silhouettes.json",
            {
                "frames": coverage,
                "rim_pixels": rims,  # edge pixels on a hole's rim (value 128)
                "config": asdict(cfg),
                "refined": refined,  # refine: image, per frame
                "mesh": str(mesh_path),
                "hull": str(hull_points) if hull_points is not None else None,
                "hull_faces_removed": n_faces - len(faces),
                "sampled_only": frames is not None,
                "seconds": round(time.perf_counter() - t0, 2),
            },
        )
    empty = [n for n, c in coverage.items() if c == 0]
    if empty:
        log.warning("silhouettes: G is outside %d frames (%s...)", len(empty), empty[:3])
    kept = [n for n, r in refined.items() if not r["refined"] and r["reason"] != NO_RIM]
    if kept:
        log.warning(
            "silhouettes: %d of %d frames keep G's mask (%s: %s)",
            len(kept),
            len(refined),
            kept[0],
            refined[kept[0]]["reason"],
        )
    log.info("silhouettes: %d frames in %.1f s", len(coverage), time.perf_counter() - t0)
    return coverage


def without_hull(verts: np.ndarray, faces: np.ndarray, hull_pts: np.ndarray) -> np.ndarray:
    """G's faces (F, 3) less those the visual hull made: the faces whose centre lies
    within two of the hull points' spacings of one (`hull_pts` (M, 3), SfM space as
    `verts`). The hull's points lie only where no depth sample is near, so what is
    left is the surface of the depth samples, with the holes they left."""
    from scipy.spatial import cKDTree

    if len(hull_pts) < 2 or not len(faces):
        return faces
    tree = cKDTree(hull_pts)
    spacing = float(np.median(tree.query(hull_pts, k=2)[0][:, 1]))
    d, _ = tree.query(verts[faces].mean(axis=1), distance_upper_bound=2.0 * spacing)
    return faces[~np.isfinite(d)]


def _refined(mask: np.ndarray, frame: Path, cfg: SilhouetteConfig) -> tuple[np.ndarray, dict]:
    """G's mask moved to the head's outline in `frame`; its edge pixels that still
    lie on G's rim pixels stay RIM."""
    image = cv2.imread(str(frame), cv2.IMREAD_COLOR)
    if image is None:
        raise InputError(frame, "frame missing or unreadable")
    head, figures = refine(image, mask, cfg)
    m = (head > 0).astype(np.uint8)
    edge = (m & ~cv2.erode(m, np.ones((3, 3), np.uint8))) > 0
    head[edge & (mask == RIM)] = RIM
    return head, figures
