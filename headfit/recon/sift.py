"""SIFT features with OpenCV, written into a COLMAP database.

COLMAP's CPU SIFT (VLFeat) takes about 0.8 s for a 1024-pixel frame here; OpenCV's
takes about 0.2 s for the same octaves and the same number of features, so on a CPU
the sfm stage extracts with OpenCV and lets COLMAP match and map. The database rows
are what COLMAP's own extractor writes: images, the one shared camera, rigs and
frames come from `pycolmap.import_images`; keypoints in COLMAP's convention (full
frame pixels, pixel centres at +0.5, scale in pixels, orientation in radians) and
RootSIFT descriptors as unsigned bytes (COLMAP's default L1_ROOT normalisation).
"""

from __future__ import annotations

from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from headfit.core.errors import InputError

MAX_STRETCH = 4.0  # beyond this a frame is too dark to hold features worth finding


def stretched(grey: np.ndarray) -> np.ndarray:
    """The frame brightened so that its 99.5th percentile is white (at most
    MAX_STRETCH times). SIFT's contrast threshold is absolute: a photo exposed at
    0.56 times gave a third of its features (docs/limits.md); its descriptors are
    normalised, so only the detection needs the gain undone."""
    hi = float(np.percentile(grey, 99.5))
    gain = min(MAX_STRETCH, 255.0 / max(hi, 1.0))
    if gain <= 1.0:
        return grey
    return np.clip(grey.astype(np.float32) * gain, 0, 255).astype(np.uint8)


def sift_features(
    path: Path,
    max_image_size: int,
    max_num_features: int,
    first_octave: int = 0,
    stretch: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Keypoints (N, 4) float32 (x, y, scale, orientation; frame pixels, centres at
    +0.5) and descriptors (N, 128) uint8 of one frame, spread over it
    (`spread_out`); `stretch`: on the frame's grey levels `stretched`."""
    grey = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if grey is None:
        raise InputError(path, "cannot be read as an image")
    if stretch:
        grey = stretched(grey)
    return _sift(grey, None, max_image_size, max_num_features, first_octave, 0.02)


def sift_in_mask(
    grey: np.ndarray,
    mask: np.ndarray,
    max_num_features: int,
    contrast: float,
    first_octave: int = 0,
    cells: int = 128,
) -> tuple[np.ndarray, np.ndarray]:
    """`sift_features` of a grey frame inside `mask` (bool, the frame's size) only, on
    the mask's bounding box at the frame's own resolution, with SIFT's contrast
    threshold `contrast`; keypoints in frame pixels, as `sift_features`."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return np.zeros((0, 4), np.float32), np.zeros((0, 128), np.uint8)
    x0, x1, y0, y1 = int(xs.min()), int(xs.max()) + 1, int(ys.min()), int(ys.max()) + 1
    kp, desc = _sift(
        grey[y0:y1, x0:x1],
        mask[y0:y1, x0:x1],
        0,
        max_num_features,
        first_octave,
        contrast,
        cells,
    )
    kp[:, 0] += x0
    kp[:, 1] += y0
    return kp, desc


def _sift(
    grey: np.ndarray,
    mask: np.ndarray | None,
    max_image_size: int,
    max_num_features: int,
    first_octave: int,
    contrast: float,
    cells: int = 128,
) -> tuple[np.ndarray, np.ndarray]:
    h, w = grey.shape
    s = min(1.0, max_image_size / max(h, w)) if max_image_size > 0 else 1.0
    small = grey
    if s < 1.0:
        size = (max(1, round(w * s)), max(1, round(h * s)))
        small = cv2.resize(grey, size, interpolation=cv2.INTER_AREA)
    # OpenCV's pyramid always starts from its input doubled (COLMAP's first_octave
    # -1). For COLMAP's default here, first_octave 0 (the pyramid starts at
    # max_image_size), it gets the frame at half that size: the same octaves, a
    # quarter of the work, and at wide baselines better cameras than with the
    # frame doubled (whose finest features repeat poorly from view to view).
    if first_octave >= 0:
        small = cv2.resize(
            small,
            (max(1, round(small.shape[1] / 2)), max(1, round(small.shape[0] / 2))),
            interpolation=cv2.INTER_AREA,
        )
    small_mask = None
    if mask is not None:
        small_mask = cv2.resize(
            mask.astype(np.uint8) * 255, small.shape[::-1], interpolation=cv2.INTER_NEAREST
        )
    sx, sy = w / small.shape[1], h / small.shape[0]
    # contrastThreshold 0.02 is COLMAP's peak threshold (0.02 / 3 layers): weakly
    # textured frames (a bald scalp) keep as many features as with COLMAP. The
    # precise upscale maps pixel x to 2x (the plain one shifts every keypoint by a
    # quarter pixel).
    sift = cv2.SIFT_create(contrastThreshold=contrast, enable_precise_upscale=True)
    kps = sift.detect(small, small_mask)
    if not kps:
        return np.zeros((0, 4), np.float32), np.zeros((0, 128), np.uint8)
    keep = spread_out(
        np.array([k.pt for k in kps], np.float64),
        np.array([k.response for k in kps], np.float64),
        small.shape,
        max_num_features,
        cells,
    )
    kps, desc = sift.compute(small, [kps[i] for i in keep])
    kp = np.array([(*k.pt, k.size, k.angle) for k in kps], np.float64)
    if desc is None or len(kp) == 0:
        return np.zeros((0, 4), np.float32), np.zeros((0, 128), np.uint8)
    d = desc.astype(np.float64)
    out = np.empty((len(kp), 4), np.float32)
    out[:, 0] = (kp[:, 0] + 0.5) * sx  # COLMAP: pixel centres at +0.5
    out[:, 1] = (kp[:, 1] + 0.5) * sy
    out[:, 2] = kp[:, 2] * 0.5 * (sx + sy) / 2  # OpenCV's size is a diameter
    out[:, 3] = np.radians(kp[:, 3])
    # RootSIFT (L1-normalise, square root): unit L2 norm, stored as round(512 x)
    d /= np.maximum(d.sum(axis=1, keepdims=True), 1e-12)
    d = np.sqrt(d)
    return out, np.minimum(np.round(512.0 * d), 255).astype(np.uint8)


def spread_out(
    xy: np.ndarray, response: np.ndarray, shape: tuple[int, int], n: int, cells: int = 128
) -> np.ndarray:
    """Indices of at most `n` keypoints spread over the frame: the strongest of every
    cell of a grid of about `cells` cells first, then the second strongest of every
    cell, and so on (strongest first within a round). The strongest `n` of a frame
    lie on its highest-contrast texture, in a room the walls; a head's skin, of
    lower contrast, would get few, and dense depth ranges come from the points on it."""
    if len(xy) <= n:
        return np.argsort(-response, kind="stable")
    h, w = shape
    side = np.sqrt(h * w / cells)
    nx, ny = max(1, round(w / side)), max(1, round(h / side))
    cx = np.clip((xy[:, 0] / w * nx).astype(np.int64), 0, nx - 1)
    cy = np.clip((xy[:, 1] / h * ny).astype(np.int64), 0, ny - 1)
    cell = cy * nx + cx
    order = np.lexsort((-response, cell))  # by cell, strongest first
    sorted_cells = cell[order]
    start = np.r_[0, np.flatnonzero(np.diff(sorted_cells)) + 1]
    rank = np.empty(len(xy), np.int64)
    rank[order] = np.arange(len(xy)) - np.repeat(start, np.diff(np.r_[start, len(xy)]))
    return np.lexsort((-response, rank))[:n]


def _features_in_order(
    frames_dir: Path,
    names: list[str],
    max_image_size: int,
    max_num: int,
    first_octave: int,
    threads: int,
    stretch: bool = False,
) -> Iterator[tuple[str, np.ndarray, np.ndarray]]:
    """Features of `names` in their order, computed `threads` at a time (OpenCV frees
    the GIL while it works, so threads run in parallel)."""
    with ThreadPoolExecutor(max(1, threads)) as pool:
        futures = [
            pool.submit(
                sift_features, frames_dir / n, max_image_size, max_num, first_octave, stretch
            )
            for n in names
        ]
        for name, fut in zip(names, futures, strict=True):
            kp, desc = fut.result()
            yield name, kp, desc


def write_features(
    db_path: Path,
    frames_dir: Path,
    names: list[str],
    max_image_size: int,
    max_num_features: int,
    first_octave: int,
    threads: int,
    stretch: bool = False,
) -> None:
    """Write the features of the database's images named in `names`, in order; a
    killed run leaves whole images behind, which a rerun skips."""
    import pycolmap

    db = pycolmap.Database.open(str(db_path))
    try:
        ids = {im.name: im.image_id for im in db.read_all_images()}
        missing = [n for n in names if n not in ids]
        if missing:
            raise InputError(db_path, f"{len(missing)} frames not imported, e.g. {missing[0]}")
        prev = cv2.getNumThreads()
        cv2.setNumThreads(1)  # the parallelism is across frames
        try:
            for name, kp, desc in _features_in_order(
                frames_dir, names, max_image_size, max_num_features, first_octave, threads, stretch
            ):
                image_id = ids[name]
                # keypoints first, then descriptors: a run killed in between left
                # keypoints only, which are replaced
                if db.exists_keypoints(image_id):
                    db.update_keypoints(image_id, kp)
                else:
                    db.write_keypoints(image_id, kp)
                db.write_descriptors(
                    image_id, pycolmap.FeatureDescriptors(pycolmap.FeatureExtractorType.SIFT, desc)
                )
        finally:
            cv2.setNumThreads(prev)
    finally:
        db.close()
