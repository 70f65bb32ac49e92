"""The SfM stage's features database: which frames, their cameras (one per frame size
and EXIF camera), SIFT features (OpenCV's or COLMAP's), the settings they were made
with (a change starts the database over), and the cameras' records for the summary."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from headfit.core.atomic import read_json, remove, write_json
from headfit.core.errors import InputError
from headfit.core.log import get_logger
from headfit.recon.sfm_config import SfmConfig, device, feature_backend

log = get_logger()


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
                device=device(),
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


def read_images(db_path: Path) -> list:
    import pycolmap

    db = pycolmap.Database.open(str(db_path))
    try:
        return db.read_all_images()
    finally:
        db.close()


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


def keypoint_counts(db_path: Path) -> np.ndarray:
    import pycolmap

    db = pycolmap.Database.open(str(db_path))
    try:
        return np.array([db.num_keypoints_for_image(im.image_id) for im in db.read_all_images()])
    finally:
        db.close()
