"""SfM's matching and mapping steps, shared by the room's model (`headfit.recon.sfm`)
and the head's (`headfit.recon.sfm_head`): keyframes, sequential and loop-closing
(or exhaustive) matching with pycolmap, incremental or global mapping, and the
frames between keyframes registered by tracking.

Loop closing never uses COLMAP's loop detection: it needs a vocabulary tree that
COLMAP downloads, and offline it aborts the whole process. Instead every k-th frame
is matched exhaustively with the others of that subset, which closes a 360-degree
orbit just as well for a video.
"""

from __future__ import annotations

import itertools
import math
import time
from pathlib import Path
from typing import Any

from headfit.core.log import get_logger
from headfit.recon.sfm_config import SfmConfig, device

log = get_logger()


def keyframes(names: list[str], cfg: SfmConfig, mode: str, video: bool = True) -> list[str]:
    """The frames the mapper sees: every k-th of a long video; every photo of a photo
    set (photos are far apart: nothing to track between them)."""
    if (
        not video
        or mode != "sequential"
        or cfg.max_keyframes <= 0
        or len(names) <= cfg.max_keyframes
    ):
        return list(names)
    step = math.ceil(len(names) / cfg.max_keyframes)
    return names[::step]


def loop_pairs(names: list[str], every: int, overlap: int) -> list[tuple[str, str]]:
    """Exhaustive pairs among every `every`-th frame, minus those sequential matching covers."""
    if every <= 0:
        return []
    idx = list(range(0, len(names), every))
    return [(names[i], names[j]) for i, j in itertools.combinations(idx, 2) if j - i > overlap]


def matching_mode(cfg: SfmConfig, meta: dict[str, Any]) -> str:
    """Photos (a folder of images) need not be in orbit order: match them all with all
    when there are few; a video's frames are, so sequential plus loop closing."""
    if cfg.matching != "auto":
        return cfg.matching
    photos = meta.get("source_type") == "images"
    return "exhaustive" if photos and len(meta["frames"]) <= 200 else "sequential"


def _matcher(db_path: Path, cfg: SfmConfig, guided: bool = False):
    """A function running one pycolmap matcher with the shared options, timed."""
    import pycolmap

    mopt = pycolmap.FeatureMatchingOptions()
    mopt.num_threads = 1 if cfg.deterministic else cfg.threads
    mopt.use_gpu = bool(pycolmap.has_cuda)
    mopt.guided_matching = guided
    verify = pycolmap.TwoViewGeometryOptions()
    verify.ransac.random_seed = cfg.seed

    def run_matcher(func, pairing, what: str) -> None:
        t0 = time.perf_counter()
        func(
            str(db_path),
            matching_options=mopt,
            pairing_options=pairing,
            verification_options=verify,
            device=device(),
        )
        log.info("matching: %s in %.1f s", what, time.perf_counter() - t0)

    return run_matcher


def match(
    db_path: Path, names: list[str], cfg: SfmConfig, work: Path, mode: str, guided: bool = False
) -> None:
    """Sequential and loop-closing (or exhaustive) matching, guided or not; COLMAP skips
    pairs already in the database."""
    import pycolmap

    run_matcher = _matcher(db_path, cfg, guided)
    if mode == "exhaustive":
        run_matcher(
            pycolmap.match_exhaustive,
            pycolmap.ExhaustivePairingOptions(),
            f"exhaustive over {len(names)} images",
        )
        return
    seq = pycolmap.SequentialPairingOptions()
    seq.overlap = cfg.overlap
    seq.quadratic_overlap = False  # True pairs frames 1, 2, 4, 8 ... apart
    seq.loop_detection = False  # never: it downloads a vocabulary tree, then aborts offline
    seq.num_threads = 1 if cfg.deterministic else cfg.threads
    run_matcher(pycolmap.match_sequential, seq, f"sequential, overlap {cfg.overlap}")
    pairs = loop_pairs(names, cfg.loop_every, cfg.overlap)
    if pairs:
        pair_file = work / "loop_pairs.txt"
        pair_file.write_text("".join(f"{a} {b}\n" for a, b in pairs))
        imp = pycolmap.ImportedPairingOptions()
        imp.match_list_path = str(pair_file)
        run_matcher(pycolmap.match_image_pairs, imp, f"{len(pairs)} loop pairs")


def verify_matches(db_path: Path, pairs_path: Path, cfg: SfmConfig) -> None:
    """Two-view geometry of the pairs listed in `pairs_path` from the matches the
    database holds for them (COLMAP's verification, seeded)."""
    import pycolmap

    verify = pycolmap.TwoViewGeometryOptions()
    verify.ransac.random_seed = cfg.seed
    pycolmap.verify_matches(str(db_path), str(pairs_path), verify)


def guided_marker(db_path: Path) -> Path:
    """Present once a run has begun matching `db_path` again, guided: a resumed run
    then matches guided from the start (and the marker goes with the database when
    that starts over, as SQLite's -wal and -shm do)."""
    return db_path.with_name(db_path.name + "-guided")


def clear_matches(db_path: Path) -> None:
    """Drop every pair's matches and two-view geometry (the features stay)."""
    import pycolmap

    db = pycolmap.Database.open(str(db_path))
    try:
        db.clear_two_view_geometries()
        db.clear_matches()
    finally:
        db.close()


def _map(db_path: Path, frames_dir: Path, out: Path, cfg: SfmConfig, mapper: str) -> dict:
    import pycolmap

    threads = 1 if cfg.deterministic else cfg.threads
    if mapper == "global":
        opt = pycolmap.GlobalPipelineOptions()
        opt.num_threads = threads
        opt.random_seed = cfg.seed
        opt.mapper.num_threads = threads
        opt.mapper.random_seed = cfg.seed
        opt.mapper.rotation_averaging.random_seed = cfg.seed
        opt.mapper.global_positioning.random_seed = cfg.seed
        opt.mapper.retriangulation.random_seed = cfg.seed
        if not pycolmap.has_cuda:
            opt.mapper.global_positioning.use_gpu = False
            opt.mapper.bundle_adjustment.ceres.use_gpu = False
        return pycolmap.global_mapping(str(db_path), str(frames_dir), str(out), opt)
    opt = pycolmap.IncrementalPipelineOptions()
    opt.num_threads = threads
    opt.random_seed = cfg.seed
    opt.mapper.num_threads = threads
    opt.mapper.random_seed = cfg.seed
    opt.extract_colors = False  # re-reads every frame; nothing downstream uses the colours
    # A video's frames form a chain: global bundle adjustment less often than COLMAP's
    # default (every 10% of growth) keeps the accuracy at a fraction of the time.
    opt.ba_global_frames_ratio = cfg.ba_global_ratio
    opt.ba_global_points_ratio = cfg.ba_global_ratio
    opt.ba_global_max_refinements = 2
    opt.mapper.ba_global_ignore_redundant_points3D = True
    opt.mapper.abs_pose_min_num_inliers = cfg.min_pose_inliers
    opt.mapper.abs_pose_min_inlier_ratio = cfg.min_pose_inlier_ratio
    return pycolmap.incremental_mapping(str(db_path), str(frames_dir), str(out), opt)


def reconstruct(db_path: Path, frames_dir: Path, n_frames: int, cfg: SfmConfig, work: Path):
    """The largest reconstruction, with the mapper that produced it and the model sizes."""
    tried: list[dict[str, Any]] = []
    best = None
    order = [cfg.mapper] + [m for m in ("global", "incremental") if m != cfg.mapper]
    for mapper in order:
        out = work / f"mapping_{mapper}"
        out.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        try:
            models = _map(db_path, frames_dir, out, cfg, mapper)
        except Exception as exc:  # a mapper failure is a reason to try the other one
            log.warning("mapping: %s mapper failed: %s", mapper, exc)
            models = {}
        sizes = sorted((r.num_reg_images() for r in models.values()), reverse=True)
        tried.append(
            {"mapper": mapper, "seconds": round(time.perf_counter() - t0, 2), "models": sizes}
        )
        log.info("mapping: %s gave models of %s registered frames", mapper, sizes or "no")
        if models:
            rec = max(models.values(), key=lambda r: r.num_reg_images())
            if best is None or rec.num_reg_images() > best[0].num_reg_images():
                best = (rec, mapper, sizes)
            if rec.num_reg_images() >= cfg.min_registered_fraction * n_frames:
                break
    return best, tried


def register_rest(
    rec, frames_dir: Path, names: list[str], keys: list[str], cfg: SfmConfig
) -> dict[str, Any]:
    """The frames of `names` between the keyframes `keys`, registered in `rec` by
    tracking (`headfit.recon.sfm_track`)."""
    from headfit.recon.sfm_track import TrackConfig, register_between

    return register_between(
        rec,
        frames_dir,
        names,
        keys,
        TrackConfig(
            work_max_side=cfg.max_image_size,
            seed=cfg.seed,
            # every frame has a keyframe within half a step; look a step away
            max_keyframe_gap=max(4, math.ceil(len(names) / len(keys))),
        ),
        threads=cfg.threads,
    )
