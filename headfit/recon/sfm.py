"""Structure from motion with pycolmap: SIFT, sequential + loop-closing matching, mapping.

Inputs: `frames/` and `frames.json` (the frames stage). Outputs in `sfm/`:
`database.db` (features and matches: the resume point), `model/` (COLMAP binary
model of the largest reconstruction, in SfM space: COLMAP's world frame, unknown
scale), `summary.json`.

The matching and mapping steps are `headfit.recon.sfm_mapping`'s (loop closing
without COLMAP's loop detection, which downloads a vocabulary tree). With
`head_frame` (the default) the room's model only starts the head's own
(`headfit.recon.sfm_head`): the model written places each camera relative to the
head, and the summary's `head_frame` says so, with how the sitter moved.
"""

from __future__ import annotations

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
from headfit.recon.sfm_config import SfmConfig, feature_backend
from headfit.recon.sfm_database import (
    camera_records,
    extract,
    frame_names,
    keypoint_counts,
    open_database,
)
from headfit.recon.sfm_mapping import (  # noqa: F401 (the stage's steps, by their old names)
    clear_matches,
    guided_marker,
    keyframes,
    loop_pairs,
    match,
    matching_mode,
    reconstruct,
    register_rest,
)

log = get_logger()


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

    for pattern in (".sfm.*.tmp", ".head.*.tmp"):  # a killed run's scratch folders
        for stale in out_dir.glob(pattern):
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
        head_frame: dict[str, Any] = {"used": "room", "reason": "sfm.head_frame is off"}
        if cfg.head_frame:
            from headfit.recon.sfm_head import head_model

            t0 = time.perf_counter()
            rec, head_frame = head_model(rec, db_path, frames_dir, names, keys, cfg, mode)
            timings["head_frame_s"] = round(time.perf_counter() - t0, 2)
            log.info("%s: %s", name, head_frame["reason"])
        tracking = None
        if len(keys) < len(names) and head_frame["used"] == "room":
            t0 = time.perf_counter()
            tracking = register_rest(rec, frames_dir, names, keys, cfg)
            timings["tracking_s"] = round(time.perf_counter() - t0, 2)
            log.info(
                "tracking: registered %d of the %d frames between keyframes",
                tracking["tracked"],
                len(names) - len(keys),
            )
        elif len(keys) < len(names):
            tracking = {"tracked": head_frame.get("tracked", 0)}  # against the head's model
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
        "head_frame": head_frame,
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
