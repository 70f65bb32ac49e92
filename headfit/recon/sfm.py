"""Structure from motion with pycolmap: SIFT, sequential + loop-closing matching, mapping.

Inputs: `frames/` and `frames.json` (the frames stage). Outputs in `sfm/`:
`database.db` (features and matches: the resume point), `model/` (COLMAP binary
model of the largest reconstruction, in SfM space: COLMAP's world frame, unknown
scale), `summary.json`.

Loop closing never uses COLMAP's loop detection: it needs a vocabulary tree that
COLMAP downloads, and offline it aborts the whole process. Instead every k-th frame
is matched exhaustively with the others of that subset, which closes a 360-degree
orbit just as well for a video.
"""

from __future__ import annotations

import itertools
import math
import tempfile
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from headfit.core.atomic import atomic_dir, read_json, remove, write_json
from headfit.core.errors import HeadfitError, InputError
from headfit.core.log import get_logger
from headfit.recon.sfm_config import SfmConfig, device, feature_backend
from headfit.recon.sfm_database import (
    camera_records,
    extract,
    frame_names,
    keypoint_counts,
    open_database,
)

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


def reprojection_errors(rec) -> np.ndarray:
    """Per-observation reprojection errors (px) of a pycolmap Reconstruction."""
    errs = [p.error for p in rec.points3D.values()]
    return np.asarray(errs, dtype=np.float64)


def run(
    frames_dir: Path | str,
    out_dir: Path | str,
    cfg: SfmConfig,
    video: str = "",
    ground_truth: Path | str | None = None,
    stop_after: str = "",
) -> dict[str, Any]:
    """Run (or resume) SfM for one video; returns the summary written to summary.json.

    `stop_after` ("features" or "matches") ends the run early, leaving the database
    for a later run to resume (and lets a cluster split the steps over jobs).
    """
    import pycolmap

    frames_dir, out_dir = Path(frames_dir), Path(out_dir)
    name = video or str(frames_dir)
    meta = read_json(frames_dir.parent / "frames.json")
    cfg = cfg.for_source(meta.get("source_type"))
    names = frame_names(frames_dir, meta)
    if len(names) < 3:
        raise InputError(frames_dir, f"{len(names)} frames: SfM needs at least 3")
    out_dir.mkdir(parents=True, exist_ok=True)
    pycolmap.set_random_seed(cfg.seed)
    db_path = out_dir / "database.db"
    timings: dict[str, float] = {}

    mode = matching_mode(cfg, meta)
    keys = keyframes(names, cfg, mode, video=meta.get("source_type") != "images")
    if len(keys) < len(names):
        log.info(
            "keyframes: %d of %d frames (every %d-th)",
            len(keys),
            len(names),
            math.ceil(len(names) / cfg.max_keyframes),
        )
    t0 = time.perf_counter()
    open_database(db_path, cfg)
    n_new = extract(db_path, frames_dir, keys, meta, cfg)
    timings["features_s"] = round(time.perf_counter() - t0, 2)
    n_kp = keypoint_counts(db_path)
    if np.median(n_kp) < 50:
        raise HeadfitError(
            f"{name}: median {int(np.median(n_kp))} SIFT features per frame: the frames have "
            "too little texture (blurred, over-exposed or blank) for SfM"
        )
    if stop_after == "features":
        return {"stopped_after": "features", "features_extracted": n_new}

    for stale in out_dir.glob(".sfm.*.tmp"):  # a killed run's scratch folder
        remove(stale)
    with tempfile.TemporaryDirectory(prefix=".sfm.", suffix=".tmp", dir=out_dir) as tmp:
        work = Path(tmp)
        guided = cfg.guided_matching == "always" or guided_marker(db_path).exists()
        t0 = time.perf_counter()
        match(db_path, keys, cfg, work, mode, guided)
        timings["matching_s"] = round(time.perf_counter() - t0, 2)
        if stop_after == "matches":
            return {"stopped_after": "matches", "features_extracted": n_new}
        t0 = time.perf_counter()
        best, tried = reconstruct(db_path, frames_dir, len(keys), cfg, work)
        timings["mapping_s"] = round(time.perf_counter() - t0, 2)
        first = best[0].num_reg_images() if best is not None else 0
        if cfg.guided_matching == "missed" and not guided and first < len(keys):
            # The guided model is kept whatever it registers: a resumed run, which
            # finds the marker, maps the same guided matches.
            log.info(
                "%s: %d of %d frames registered; matching every pair again, guided",
                name,
                first,
                len(keys),
            )
            guided = True
            # Cleared before the marker is set: a run killed in between matches
            # plainly again and comes back here, never maps plain matches as guided.
            clear_matches(db_path)
            guided_marker(db_path).touch()
            t0 = time.perf_counter()
            match(db_path, keys, cfg, work, mode, guided)
            timings["guided_matching_s"] = round(time.perf_counter() - t0, 2)
            t0 = time.perf_counter()
            best, more = reconstruct(db_path, frames_dir, len(keys), cfg, work / "guided")
            timings["guided_mapping_s"] = round(time.perf_counter() - t0, 2)
            tried = [*tried, *({**t, "guided": True} for t in more)]
        if best is None:
            raise HeadfitError(f"{name}: SfM registered no frames (no reconstruction)")
        rec, mapper, sizes = best
        tracking = None
        if len(keys) < len(names):
            from headfit.recon.sfm_track import TrackConfig, register_between

            t0 = time.perf_counter()
            tracking = register_between(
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
            timings["tracking_s"] = round(time.perf_counter() - t0, 2)
            log.info(
                "tracking: registered %d of the %d frames between keyframes",
                tracking["tracked"],
                len(names) - len(keys),
            )
        n_reg = rec.num_reg_images()
        fraction = n_reg / len(names)
        if len(sizes) > 1 and sizes[1] >= 3:
            log.warning(
                "%s: the frames split into %d models (%s registered frames); keeping the largest",
                name,
                len(sizes),
                sizes,
            )
        if fraction < cfg.min_registered_fraction:
            split = (
                f"; the frames split into {len(sizes)} separate models of {sizes} frames"
                " (a gap or a jump in the video, or a stretch without texture)"
                if len(sizes) > 1
                else ""
            )
            raise HeadfitError(
                f"{name}: SfM registered {n_reg} of {len(names)} frames ({fraction:.0%}), "
                f"below min_registered_fraction {cfg.min_registered_fraction:.0%}{split}"
            )
        with atomic_dir(out_dir / "model") as model_tmp:
            rec.write_binary(str(model_tmp))

    errs = reprojection_errors(rec)
    cameras = camera_records(rec, meta, cfg)
    summary: dict[str, Any] = {
        "video": name,
        "n_frames": len(names),
        "registered": n_reg,
        "registered_fraction": round(fraction, 4),
        "n_models": len(sizes),
        "model_sizes": sizes,
        "mapper": mapper,
        "matching": mode,
        "guided_matching": guided,
        "keyframes": len(keys),
        "registered_by_tracking": tracking["tracked"] if tracking else 0,
        "features": feature_backend(cfg),
        "mapping_attempts": tried,
        "points3d": rec.num_points3D(),
        "reprojection_error_px": round(float(errs.mean()), 4) if len(errs) else None,
        "camera": cameras[0],  # the one of most registered frames
        "cameras": cameras,
        "features_extracted": n_new,
        "median_features": int(np.median(n_kp)),
        "timings": timings,
        "config": asdict(cfg),
        "cuda": bool(pycolmap.has_cuda),
    }
    if ground_truth:
        from headfit.recon.truth import camera_errors

        summary["truth"] = camera_errors(rec, meta, ground_truth)
    write_json(out_dir / "summary.json", summary)
    log.info(
        "%s: registered %d/%d frames, %d points, reprojection %.2f px",
        name,
        n_reg,
        len(names),
        rec.num_points3D(),
        summary["reprojection_error_px"] or math.nan,
    )
    return summary


def clean(out_dir: Path) -> None:
    """Remove a run's outputs (not the database) so that a rerun rewrites them."""
    for p in ("model", "summary.json"):
        remove(out_dir / p)
