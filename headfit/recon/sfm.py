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
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from headfit.core.atomic import atomic_dir, read_json, remove, write_json
from headfit.core.errors import HeadfitError, InputError
from headfit.core.log import get_logger

log = get_logger()


GUIDED = ("never", "always", "missed")


@dataclass(frozen=True)
class SfmConfig:
    """Options of the sfm stage (config section `sfm`)."""

    max_image_size: int = 1024  # SIFT runs on frames downscaled to this long side (px)
    max_num_features: int = 2048
    # auto: COLMAP's SIFT on CUDA, OpenCV's on a CPU (about 4x faster than COLMAP's
    # CPU SIFT for the same features); or colmap / opencv
    features: str = "auto"
    # A video of more frames maps every k-th frame only (k = ceil(frames / this); 0:
    # all), and registers the frames between by tracking and PnP (sfm_track.py)
    max_keyframes: int = 125
    first_octave: int = 0  # COLMAP default -1 doubles the image first: 4x the work
    focal_factor: float = 0.8  # initial focal = factor * long side, without metadata
    matching: str = "auto"  # auto: exhaustive for photo folders of <= 200, else sequential
    # sequential matching: each frame with the next `overlap` (the benchmark's
    # keyframes are 2.9 degrees apart: 6 spans 17 degrees; 10 took 70 s more for
    # matching and mapping with no gain in the cameras' accuracy)
    overlap: int = 6
    loop_every: int = 10  # loop closing: exhaustive among every k-th frame (0: off)
    mapper: str = "incremental"  # or "global" (GLOMAP in COLMAP); see the README
    ba_global_ratio: float = 1.6  # incremental: global BA when the model grew by 60%
    # A frame joins the model with at least this many PnP inliers, and this share of
    # its matches (COLMAP's defaults)
    min_pose_inliers: int = 30
    min_pose_inlier_ratio: float = 0.25
    # Photo sets (a folder of images): views metres apart need finer, more numerous
    # features (Livia: 26 of 39 photos registered with the video settings, 38 with
    # these), and a photo seen from few others has fewer inliers to join with.
    photo_max_image_size: int = 1920
    photo_max_num_features: int = 8192
    photo_first_octave: int = -1
    photo_min_pose_inliers: int = 15
    photo_min_pose_inlier_ratio: float = 0.1
    # Guided matching looks again for each pair's matches along the two-view
    # geometry its plain matches gave: never, always, or `missed` (all pairs matched
    # again, guided, when the plain matches' model leaves frames out). Photos metres
    # apart share few features that pass the ratio test alone: every other photo of
    # Livia's pass 1 (20, 18 degrees apart) 15 -> 19 of 20 registered, at five times
    # the matching time (14 -> 71 s), which `missed` spends only on a set that needs
    # it. A video's neighbours are a few degrees apart and have matches to spare.
    guided_matching: str = "never"
    photo_guided_matching: str = "missed"
    # Each photo of a set is metered on its own, and SIFT's threshold is absolute:
    # OpenCV's SIFT sees each photo brightened so that its 99.5th percentile is white
    # (Livia drifting in exposure: 26 -> 31 of 38 registered). Videos are left alone
    # until the benchmark cohort, whose frames it would all change, is rerun with it;
    # COLMAP's extractor (`features: colmap`) never stretches (docs/limits.md).
    stretch_exposure: bool = False
    photo_stretch_exposure: bool = True
    min_registered_fraction: float = 0.5
    seed: int = 0
    # Match and map on one thread. Ceres sums over threads in a run-dependent order,
    # so with several the model changes by about 1e-15 between runs, and a later
    # threshold can turn that into a different G. COLMAP's CPU matcher on two
    # threads now and then writes other matches for a few pairs (two fresh demo
    # runs: 4 of 766 pairs, 439 against 884 matches), and the whole video's result
    # changes; on one thread it took 55 s where two took 64 s here (the machine
    # busy). Features use all `threads` either way (they are deterministic).
    deterministic: bool = True
    threads: int = 1

    def __post_init__(self) -> None:
        if self.features not in ("auto", "colmap", "opencv"):
            raise HeadfitError(
                f"sfm: features must be auto, colmap or opencv, not {self.features!r}"
            )
        if self.max_keyframes < 0:
            raise HeadfitError("sfm: max_keyframes must be >= 0 (0: every frame)")
        if self.matching not in ("auto", "sequential", "exhaustive"):
            raise HeadfitError(
                f"sfm: matching must be auto, sequential or exhaustive, not {self.matching!r}"
            )
        for key in ("guided_matching", "photo_guided_matching"):
            if getattr(self, key) not in GUIDED:
                raise HeadfitError(
                    f"sfm: {key} must be one of {', '.join(GUIDED)}, not {getattr(self, key)!r}"
                )
        if self.mapper not in ("global", "incremental"):
            raise HeadfitError(
                f"sfm: mapper must be 'global' or 'incremental', not {self.mapper!r}"
            )
        if not 0.0 < self.min_registered_fraction <= 1.0:
            raise HeadfitError("sfm: min_registered_fraction must be in (0, 1]")
        if self.overlap < 1 or self.max_image_size < 64 or self.focal_factor <= 0:
            raise HeadfitError("sfm: overlap >= 1, max_image_size >= 64, focal_factor > 0")
        if self.min_pose_inliers < 4 or self.photo_min_pose_inliers < 4:
            raise HeadfitError("sfm: min_pose_inliers and photo_min_pose_inliers must be >= 4")

    def for_source(self, source_type: str | None) -> SfmConfig:
        """The settings that apply to a capture: a photo set's `photo_*` values in place
        of the video ones."""
        if source_type != "images":
            return self
        return replace(
            self,
            max_image_size=self.photo_max_image_size,
            max_num_features=self.photo_max_num_features,
            first_octave=self.photo_first_octave,
            min_pose_inliers=self.photo_min_pose_inliers,
            min_pose_inlier_ratio=self.photo_min_pose_inlier_ratio,
            stretch_exposure=self.photo_stretch_exposure,
            guided_matching=self.photo_guided_matching,
        )


def _device():
    import pycolmap

    return pycolmap.Device.cuda if pycolmap.has_cuda else pycolmap.Device.cpu


def frame_names(frames_dir: Path, meta: dict[str, Any]) -> list[str]:
    names = [f["file"] for f in meta["frames"]]
    missing = [n for n in names if not (frames_dir / n).is_file()]
    if missing:
        raise InputError(frames_dir, f"{len(missing)} frames listed in frames.json are missing")
    return names


@dataclass(frozen=True)
class CameraGroup:
    """Frames that share one SfM camera: the same size and the same EXIF camera
    (make, model, focal length). A portrait and a landscape photo of one lens are
    two groups: COLMAP's camera has one width and height."""

    width: int
    height: int
    exif: dict[str, Any]
    names: tuple[str, ...]

    def initial_params(self, cfg: SfmConfig) -> tuple[str, float, str]:
        """SIMPLE_RADIAL parameters "f,cx,cy,k", the focal length (px) and its source."""
        from headfit.capture.exif import focal_prior_px

        f, source = focal_prior_px(self.exif, self.width, self.height)
        if f <= 0:
            f, source = cfg.focal_factor * max(self.width, self.height), "focal_factor"
        return f"{f:.3f},{self.width / 2:.3f},{self.height / 2:.3f},0", f, source


def camera_groups(meta: dict[str, Any]) -> list[CameraGroup]:
    """The frames of `frames.json` grouped by camera, in order of first appearance."""
    groups: dict[tuple, list[str]] = {}
    exif: dict[tuple, dict[str, Any]] = {}
    for f in meta["frames"]:
        cam = f.get("camera") or {}
        key = (int(f["width"]), int(f["height"]), *(str(cam.get(k)) for k in sorted(cam)))
        groups.setdefault(key, []).append(f["file"])
        exif.setdefault(key, cam)
    return [CameraGroup(k[0], k[1], exif[k], tuple(v)) for k, v in groups.items()]


def _db_cameras(db) -> dict[str, int]:
    """Image name -> camera id of the images already in a database."""
    return {im.name: im.camera_id for im in db.read_all_images()}


def extract(db_path: Path, frames_dir: Path, names: list[str], meta: dict, cfg: SfmConfig) -> int:
    """SIFT for every frame not yet in the database; returns how many were extracted now.

    Each camera group of `frames.json` gets its own COLMAP camera, started from its
    EXIF focal length (or `focal_factor`); a resumed run keeps the cameras it made."""
    import pycolmap

    db = pycolmap.Database.open(str(db_path))
    try:
        done = {
            im.name
            for im in db.read_all_images()
            if db.exists_keypoints(im.image_id) and db.exists_descriptors(im.image_id)
        }
        in_db = _db_cameras(db)
    finally:
        db.close()
    todo = [n for n in names if n not in done]
    if not todo:
        log.info("features: all %d frames already in %s", len(names), db_path)
        return 0
    wanted = set(todo)
    backend = feature_backend(cfg)
    log.info("features: extracting %d of %d frames (%s SIFT)", len(todo), len(names), backend)
    ext = None
    if backend != "opencv":
        ext = pycolmap.FeatureExtractionOptions()
        ext.max_image_size = cfg.max_image_size
        ext.num_threads = cfg.threads
        ext.use_gpu = bool(pycolmap.has_cuda)
        ext.sift.max_num_features = cfg.max_num_features
        ext.sift.first_octave = cfg.first_octave
    for group in camera_groups(meta):
        new = [n for n in group.names if n in wanted]
        if not new:
            continue
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = "SIMPLE_RADIAL"
        reader.camera_params, f, source = group.initial_params(cfg)
        known = [in_db[n] for n in group.names if n in in_db]
        if known:  # a resumed run: keep the group's camera
            reader.existing_camera_id = known[0]
        log.info(
            "features: %d frames of %dx%d, focal %.0f px (%s)",
            len(new),
            group.width,
            group.height,
            f,
            source,
        )
        if backend == "opencv":
            new = [n for n in new if n not in in_db]
            if new:
                pycolmap.import_images(
                    str(db_path),
                    str(frames_dir),
                    camera_mode=pycolmap.CameraMode.SINGLE,
                    image_names=new,
                    options=reader,
                )
        else:
            pycolmap.extract_features(
                str(db_path),
                str(frames_dir),
                image_names=new,
                camera_mode=pycolmap.CameraMode.SINGLE,
                reader_options=reader,
                extraction_options=ext,
                device=_device(),
            )
    renumber_images(db_path)
    if backend == "opencv":
        from headfit.recon.sift import write_features

        write_features(
            db_path,
            frames_dir,
            todo,
            cfg.max_image_size,
            cfg.max_num_features,
            cfg.first_octave,
            cfg.threads,
            stretch=cfg.stretch_exposure,
        )
    return len(todo)


def database_settings(cfg: SfmConfig) -> dict[str, Any]:
    """What the database's features, cameras and matches were made with
    (`database.json`)."""
    return {
        "backend": feature_backend(cfg),
        "max_image_size": cfg.max_image_size,
        "max_num_features": cfg.max_num_features,
        "first_octave": cfg.first_octave,
        "stretch_exposure": cfg.stretch_exposure,
        "focal_factor": cfg.focal_factor,
        "guided_matching": cfg.guided_matching,
    }


def open_database(db_path: Path, cfg: SfmConfig) -> None:
    """Keep `db_path` (features and matches of an earlier or killed run) only if it was
    made with today's settings: a rerun after a change of the features' options
    would otherwise map yesterday's features. Records the settings of a new one."""
    record = db_path.with_suffix(".json")
    want = database_settings(cfg)
    if db_path.exists():
        have = read_json(record) if record.exists() else None
        if have == want:
            return
        log.info("features: %s was made with other settings; starting it over", db_path)
        for f in (db_path, *db_path.parent.glob(db_path.name + "-*")):  # SQLite's -wal, -shm
            remove(f)
    write_json(record, want)


def feature_backend(cfg: SfmConfig) -> str:
    import pycolmap

    if cfg.features != "auto":
        return cfg.features
    return "colmap" if pycolmap.has_cuda else "opencv"


def _read_images(db_path: Path) -> list:
    import pycolmap

    db = pycolmap.Database.open(str(db_path))
    try:
        return db.read_all_images()
    finally:
        db.close()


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


def renumber_images(db_path: Path) -> bool:
    """Give the database's images (and their frames) ids in name order.

    COLMAP's extractor numbers images in the order its threads finish them, which
    changes from run to run; pairs, the mapper's choices and so the whole model
    follow the ids. Renumbering before matching makes SfM with several threads give
    the same model every time. Returns whether anything changed."""
    import sqlite3

    con = sqlite3.connect(db_path)
    try:
        rows = con.execute("SELECT image_id, name FROM images").fetchall()
        new_id = {old: i for i, (old, _) in enumerate(sorted(rows, key=lambda r: r[1]), 1)}
        if all(old == new for old, new in new_id.items()):
            return False
        if con.execute("SELECT COUNT(*) FROM matches").fetchone()[0]:
            log.warning("features: image ids not in name order, but matches exist; kept")
            return False
        # one frame per image (one camera): its frame takes the image's new id
        frame_of = dict(
            con.execute("SELECT data_id, frame_id FROM frame_data WHERE sensor_type = 0")
        )
        new_frame = {frame_of[old]: new for old, new in new_id.items() if old in frame_of}
        off = 1 + max([*new_id, *new_id.values(), *new_frame, 0])
        with con:  # one transaction: a kill leaves the old numbering
            for table, col, ids, where in (
                ("images", "image_id", new_id, ""),
                ("keypoints", "image_id", new_id, ""),
                ("descriptors", "image_id", new_id, ""),
                ("frame_data", "data_id", new_id, " AND sensor_type = 0"),
                ("frames", "frame_id", new_frame, ""),
                ("frame_data", "frame_id", new_frame, ""),
            ):
                for old, new in ids.items():
                    con.execute(
                        f"UPDATE {table} SET {col} = ? WHERE {col} = ?{where}", (new + off, old)
                    )
                con.execute(
                    f"UPDATE {table} SET {col} = {col} - ? WHERE {col} >= ?{where}", (off, off)
                )
    finally:
        con.close()
    log.info("features: %d images renumbered in name order", len(rows))
    return True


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
            device=_device(),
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
    n_kp = _keypoint_counts(db_path)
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


def camera_records(rec, meta: dict[str, Any], cfg: SfmConfig) -> list[dict[str, Any]]:
    """The model's cameras, most registered frames first: refined parameters, the
    focal length they started from and how many frames each registered."""
    count: dict[int, int] = {}
    first: dict[int, str] = {}
    for im in rec.images.values():
        if im.has_pose:
            count[im.camera_id] = count.get(im.camera_id, 0) + 1
            first.setdefault(im.camera_id, im.name)
    group_of = {n: g for g in camera_groups(meta) for n in g.names}
    out = []
    for cid, cam in rec.cameras.items():
        if cid not in count:
            continue
        g = group_of.get(first[cid])
        prior = g.initial_params(cfg)[1:] if g else (None, None)
        out.append(
            {
                "camera_id": int(cid),
                "model": cam.model.name,
                "width": cam.width,
                "height": cam.height,
                "params": [round(float(p), 6) for p in cam.params],
                "registered": count[cid],
                "focal_prior_px": round(prior[0], 3) if prior[0] else None,
                "focal_prior_source": prior[1],
                "exif": g.exif if g else None,
            }
        )
    return sorted(out, key=lambda c: (-c["registered"], c["camera_id"]))


def _keypoint_counts(db_path: Path) -> np.ndarray:
    import pycolmap

    db = pycolmap.Database.open(str(db_path))
    try:
        return np.array([db.num_keypoints_for_image(im.image_id) for im in db.read_all_images()])
    finally:
        db.close()


def clean(out_dir: Path) -> None:
    """Remove a run's outputs (not the database) so that a rerun rewrites them."""
    for p in ("model", "summary.json"):
        remove(out_dir / p)
