"""Depth maps by COLMAP's PatchMatch stereo, when pycolmap has CUDA (pycolmap-cuda12).

The frames are undistorted into a COLMAP dense workspace (`dense/patchmatch/`:
PINHOLE cameras of at most `work_max_side` px), PatchMatch runs with geometric
consistency on the same reference frames the CPU plane sweep would use, each with
sources picked among the other references the same way (so every source has its
own depth map for the geometric pass), and the filtered geometric depth maps come
back as the CPU path's: depth along the optical axis in SfM units, 0 where
nothing was kept, on the undistorted views. Fusion is shared with the CPU path.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from headfit.core.atomic import remove
from headfit.core.errors import HeadfitError, InputError
from headfit.core.log import get_logger

log = get_logger()


def read_colmap_array(path: Path) -> np.ndarray:
    """A COLMAP dense-workspace array (depth or normal map): an ASCII header
    "width&height&channels&" then float32 data, column-major. (H, W) or (H, W, C)."""
    raw = Path(path).read_bytes()
    amps = [i for i, b in enumerate(raw[:64]) if b == ord("&")]
    if len(amps) < 3:
        raise InputError(path, "not a COLMAP dense array (no width&height&channels& header)")
    try:
        w, h, c = (int(x) for x in raw[: amps[2]].decode("ascii").split("&"))
    except ValueError as exc:
        raise InputError(path, "not a COLMAP dense array (bad header)") from exc
    n_bytes = len(raw) - amps[2] - 1
    if n_bytes != 4 * w * h * c:
        raise InputError(path, f"holds {n_bytes} bytes of data, its header says {w}x{h}x{c}")
    data = np.frombuffer(raw, np.float32, offset=amps[2] + 1)
    arr = data.reshape((w, h, c), order="F").transpose(1, 0, 2)
    return arr[:, :, 0] if c == 1 else arr


def write_patch_match_config(path: Path, sources: dict[str, list[str]]) -> None:
    """patch-match.cfg: each reference image followed by its source images."""
    path.write_text("".join(f"{ref}\n{', '.join(src)}\n" for ref, src in sources.items()))


def patch_match_depth_maps(frames_dir: Path, sfm_dir: Path, out_dir: Path, cfg):
    """(views, roi, depths, images, computed) as `dense.compute_depth_maps` returns
    them, from PatchMatch on CUDA."""
    import pycolmap

    from headfit.recon import views as dense_views

    if not pycolmap.has_cuda:
        raise HeadfitError(
            "dense: backend 'cuda' needs pycolmap built with CUDA (pycolmap-cuda12); "
            "this pycolmap has none. Use backend 'cpu' or 'auto'"
        )
    ws = out_dir / "patchmatch"
    if not (ws / "sparse" / "images.bin").is_file():
        tmp = out_dir / ".patchmatch.tmp"
        remove(tmp)  # a killed undistortion
        opts = pycolmap.UndistortCameraOptions()
        opts.max_image_size = cfg.work_max_side
        pycolmap.undistort_images(
            str(tmp),
            str(sfm_dir / "model"),
            str(frames_dir),
            undistort_options=opts,
            num_threads=cfg.threads,
        )
        tmp.rename(ws)
    urec = pycolmap.Reconstruction(str(ws / "sparse"))
    views, _ = dense_views.views_from_model(urec, cfg.work_max_side)
    if len(views) < 3:
        raise HeadfitError(f"{frames_dir}: {len(views)} registered frames, dense needs 3")
    roi = dense_views.region_of_interest(views, cfg.roi_radius)
    refs = dense_views.pick_references(len(views), cfg.n_refs)
    ref_views = [views[r] for r in refs]
    sources = {}
    for i, r in enumerate(refs):
        src = dense_views.pick_sources(ref_views, i, roi, cfg)
        if src:
            sources[views[r].name] = [ref_views[s].name for s in src]
    if len(sources) < 3:
        raise HeadfitError(
            f"{frames_dir}: {len(sources)} of {len(refs)} reference frames have another "
            f"within {cfg.wide_max_angle_deg} degrees; the CUDA backend takes its sources among "
            "the references: raise dense.n_refs"
        )
    depth_dir = ws / "stereo" / "depth_maps"

    def map_path(name: str) -> Path:
        return depth_dir / f"{name}.geometric.bin"

    def complete(name: str) -> bool:  # a killed PatchMatch can leave a short file
        try:
            read_colmap_array(map_path(name))
        except (OSError, InputError):
            return False
        return True

    missing = [n for n in sources if not complete(n)]
    if missing:
        write_patch_match_config(ws / "stereo" / "patch-match.cfg", sources)
        pm = pycolmap.PatchMatchOptions()
        pm.max_image_size = cfg.work_max_side
        pm.window_radius = cfg.window // 2
        pm.geom_consistency = True
        pm.filter = True
        pm.filter_min_num_consistent = cfg.min_consistent
        log.info("dense: PatchMatch (CUDA) on %d reference frames", len(sources))
        pycolmap.patch_match_stereo(str(ws), options=pm)
    depths: dict[int, np.ndarray] = {}
    images: dict[int, np.ndarray] = {}
    for r in refs:
        v = views[r]
        if v.name not in sources:
            log.warning("dense: %s has no neighbour in range; skipped", v.name)
            continue
        d = read_colmap_array(map_path(v.name)).astype(np.float32)
        if d.shape != (v.height, v.width):
            raise HeadfitError(
                f"{map_path(v.name)}: a {d.shape[1]}x{d.shape[0]} depth map for a "
                f"{v.width}x{v.height} view"
            )
        depths[r] = dense_views.mask_roi(d, v, roi)
        grey = cv2.imread(str(ws / "images" / v.name), cv2.IMREAD_GRAYSCALE)
        if grey is None:
            raise InputError(ws / "images" / v.name, "cannot be read as an image")
        images[r] = grey.astype(np.float32)
    # PatchMatch recomputes every reference of its config, not only the missing ones
    return views, roi, depths, images, len(sources) if missing else 0
