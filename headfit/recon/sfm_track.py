"""Register the frames between SfM's keyframes by tracking and PnP.

A 250-frame orbit moves 1.4 degrees per frame: every other frame is plenty for
the mapper, whose cost grows faster than the number of frames. The frames in
between are registered against the keyframes' model: the 2D observations of its 3D
points in the nearest registered keyframes are tracked into the frame with
pyramidal Lucas-Kanade (checked forwards and backwards), and the frame's pose is
solved from those 2D-3D pairs by PnP (COLMAP's LO-RANSAC and refinement, with the
model's refined camera). The frame joins the model with its inlier points as
observations of their 3D points, so later stages cannot tell it from a keyframe,
except that it did not take part in bundle adjustment.

Geometry: 2D points in frame pixels, COLMAP's convention (pixel centres at +0.5);
3D points and poses in SfM space.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from headfit.core.errors import InputError
from headfit.core.log import get_logger

log = get_logger()


@dataclass(frozen=True)
class TrackConfig:
    work_max_side: int = 1024  # tracking runs on frames shrunk to this longest side (px)
    max_keyframe_gap: int = 4  # look this many frames either side for registered keyframes
    window: int = 21  # Lucas-Kanade window (px, at working size)
    levels: int = 3  # pyramid levels above the working size
    max_fb_px: float = 0.5  # forward-backward disagreement allowed (px, working size)
    max_error_px: float = 4.0  # PnP RANSAC inlier threshold (px, frame size)
    min_inliers: int = 40
    min_inlier_ratio: float = 0.5
    # Tracked points per keyframe, spread over the frame: PnP needs a few hundred,
    # and tracking cost grows with their number (a keyframe holds about 1800).
    max_points: int = 600
    seed: int = 0


class _Frames:
    """Grey frames at working size, the few most recent kept (frames are visited in
    order, so each is read about once)."""

    def __init__(self, frames_dir: Path, max_side: int, keep: int = 6):
        self.dir, self.max_side, self.keep = frames_dir, max_side, keep
        self.cache: dict[str, tuple[np.ndarray, float, float]] = {}

    def get(self, name: str) -> tuple[np.ndarray, float, float]:
        """The grey frame and its x, y scale from frame pixels to working pixels."""
        if name not in self.cache:
            grey = cv2.imread(str(self.dir / name), cv2.IMREAD_GRAYSCALE)
            if grey is None:
                raise InputError(self.dir / name, "cannot be read as an image")
            h, w = grey.shape
            s = min(1.0, self.max_side / max(h, w))
            if s < 1.0:
                grey = cv2.resize(grey, (round(w * s), round(h * s)), interpolation=cv2.INTER_AREA)
            self.cache[name] = (grey, grey.shape[1] / w, grey.shape[0] / h)
            while len(self.cache) > self.keep:
                self.cache.pop(next(iter(self.cache)))
        return self.cache[name]


def _observations(rec, image) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A registered image's points with a 3D point: xy (N, 2) frame px, ids (N,),
    xyz (N, 3) SfM space."""
    pts = [(p.xy, p.point3D_id) for p in image.points2D if p.has_point3D()]
    if not pts:
        return np.zeros((0, 2)), np.zeros(0, np.int64), np.zeros((0, 3))
    xy = np.array([p[0] for p in pts], np.float64)
    ids = np.array([p[1] for p in pts], np.int64)
    xyz = np.array([rec.points3D[int(i)].xyz for i in ids], np.float64)
    return xy, ids, xyz


def _track(
    a: np.ndarray, b: np.ndarray, pts: np.ndarray, cfg: TrackConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 2) of grey image `a` (working px, OpenCV centres) tracked into `b`:
    positions (N, 2) and a mask of the tracks that came back to where they started."""
    lk = {
        "winSize": (cfg.window, cfg.window),
        "maxLevel": cfg.levels,
        "criteria": (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01),
    }
    p0 = pts.astype(np.float32).reshape(-1, 1, 2)
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(a, b, p0, None, **lk)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(b, a, p1, None, **lk)
    fb = np.linalg.norm((back - p0).reshape(-1, 2), axis=1)
    ok = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb < cfg.max_fb_px)
    h, w = b.shape
    q = p1.reshape(-1, 2)
    ok &= (q[:, 0] >= 0) & (q[:, 0] <= w - 1) & (q[:, 1] >= 0) & (q[:, 1] <= h - 1)
    return q.astype(np.float64), ok


def _spread(xy: np.ndarray, n: int, seed: int) -> np.ndarray:
    """Indices of at most `n` of the points `xy`, spread over the frame: one per cell
    of a grid first (cells in a seeded random order), then the rest at random."""
    if len(xy) <= n:
        return np.arange(len(xy))
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(xy))
    side = max(1, int(np.sqrt(n)))
    span = np.ptp(xy, axis=0) + 1e-9
    cell = np.floor((xy[order] - xy.min(axis=0)) / span * (side - 1e-9)).astype(np.int64)
    key = cell[:, 0] * side + cell[:, 1]
    _, first = np.unique(key, return_index=True)
    first = np.sort(first)
    rest = np.setdiff1d(np.arange(len(order)), first, assume_unique=True)
    pick = np.concatenate([first, rest])[:n]
    return np.sort(order[pick])


@dataclass
class _Solved:
    name: str
    xy: np.ndarray  # (N, 2) frame px, the PnP inliers
    ids: np.ndarray  # (N,) their 3D points
    pose: Any  # pycolmap.Rigid3d cam_from_world
    camera_id: int


def _solve_chunk(
    rec,
    frames_dir: Path,
    names: list[str],
    todo: list[int],
    key_pos: list[int],
    registered: dict[str, Any],
    cfg: TrackConfig,
) -> list[_Solved | str]:
    """Poses of the frames `todo` (indices into `names`, in order), each a `_Solved`
    or, where it fails, the frame's name. Reads `rec` only."""
    import pycolmap

    frames = _Frames(frames_dir, cfg.work_max_side)
    est = pycolmap.AbsolutePoseEstimationOptions()
    est.ransac.max_error = cfg.max_error_px
    est.ransac.random_seed = cfg.seed
    obs_cache: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    out: list[_Solved | str] = []
    for i in todo:
        name = names[i]
        near = sorted(
            (k for k in key_pos if abs(k - i) <= cfg.max_keyframe_gap),
            key=lambda k: (abs(k - i), k),
        )[:2]
        grey, sx, sy = frames.get(name)
        xy_all, ids_all, xyz_all = [], [], []
        seen: set[int] = set()
        for k in near:
            kname = names[k]
            if kname not in obs_cache:
                xy, ids, xyz = _observations(rec, registered[kname])
                # the same subset whichever frame asks first: seeded by the keyframe
                keep = _spread(xy, cfg.max_points, cfg.seed * 100003 + k)
                obs_cache[kname] = (xy[keep], ids[keep], xyz[keep])
                if len(obs_cache) > 6:
                    obs_cache.pop(next(iter(obs_cache)))
            xy, ids, xyz = obs_cache[kname]
            if not len(ids):
                continue
            kgrey, ksx, ksy = frames.get(kname)
            start = np.c_[xy[:, 0] * ksx - 0.5, xy[:, 1] * ksy - 0.5]
            q, ok = _track(kgrey, grey, start, cfg)
            ok &= ~np.isin(ids, list(seen))  # each 3D point once, from the nearer keyframe
            xy_all.append(np.c_[(q[ok, 0] + 0.5) / sx, (q[ok, 1] + 0.5) / sy])
            ids_all.append(ids[ok])
            xyz_all.append(xyz[ok])
            seen.update(ids[ok].tolist())
        n = len(seen)
        # a video's frames share one camera; take the nearest keyframe's if it fits
        camera_id = registered[names[near[0]]].camera_id if near else -1
        camera = rec.cameras[camera_id] if near else None
        size = (round(grey.shape[1] / sx), round(grey.shape[0] / sy))
        if camera is None or (camera.width, camera.height) != size:
            out.append(name)
            log.info("tracking: %s: no registered keyframe of its size nearby", name)
            continue
        if n < cfg.min_inliers:
            out.append(name)
            log.info("tracking: %s: %d points tracked from keyframes %s", name, n, near)
            continue
        xy = np.concatenate(xy_all)
        ids = np.concatenate(ids_all)
        xyz = np.concatenate(xyz_all)
        ans = pycolmap.estimate_and_refine_absolute_pose(xy, xyz, camera, est)
        inl = np.asarray(ans["inlier_mask"], bool) if ans else np.zeros(len(xy), bool)
        if inl.sum() < max(cfg.min_inliers, cfg.min_inlier_ratio * len(xy)):
            out.append(name)
            log.info("tracking: %s: PnP kept %d of %d points", name, int(inl.sum()), len(xy))
            continue
        out.append(_Solved(name, xy[inl], ids[inl], ans["cam_from_world"], camera_id))
    return out


def register_between(
    rec,
    frames_dir: Path,
    names: list[str],
    keyframes: list[str],
    cfg: TrackConfig,
    threads: int = 1,
) -> dict[str, Any]:
    """Add the frames of `names` that are not keyframes to the model `rec` (in
    place); returns counts of what was registered and what was not.

    The frames are solved in `threads` contiguous runs at once (each frame's pose
    depends only on the keyframes), then joined to the model in name order, so
    the model is the same for any number of threads."""
    import pycolmap

    registered = {im.name: im for im in rec.images.values() if im.has_pose}
    is_key = set(keyframes)
    pos = {n: i for i, n in enumerate(names)}
    key_pos = sorted(pos[k] for k in keyframes if k in registered)
    if not key_pos:
        return {"tracked": 0, "not_tracked": []}
    todo = [i for i, n in enumerate(names) if n not in is_key]
    chunks = [c.tolist() for c in np.array_split(np.array(todo, int), max(1, threads)) if len(c)]
    if len(chunks) > 1:
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max_workers=len(chunks)) as pool:
            parts = list(
                pool.map(
                    lambda c: _solve_chunk(rec, frames_dir, names, c, key_pos, registered, cfg),
                    chunks,
                )
            )
    else:
        parts = [_solve_chunk(rec, frames_dir, names, todo, key_pos, registered, cfg)]
    next_id = max(rec.images) + 1
    tracked, failed = 0, []
    for res in (r for part in parts for r in part):
        if isinstance(res, str):
            failed.append(res)
            continue
        image = pycolmap.Image(
            name=res.name, keypoints=res.xy, camera_id=res.camera_id, image_id=next_id
        )
        rec.add_image_with_trivial_frame(image, res.pose)
        for j, pid in enumerate(res.ids):
            rec.add_observation(int(pid), pycolmap.TrackElement(next_id, j))
        next_id += 1
        tracked += 1
    return {"tracked": tracked, "not_tracked": failed}
