"""Stage `frames`: N uniformly sampled, upright frames from a video or an image folder.

Writes `frames/NNNN.jpg` (NNNN = position in the sample, from 0000) and
`frames.json` (source, fps, total frame count, chosen source indices, timestamps,
each frame's size and, for photos, its EXIF camera: make, model, focal length;
see `headfit.exif`). Videos are decoded once, sequentially: every frame is grabbed, only the
chosen ones are retrieved and converted (seeking per frame is slow and inexact on
long-GOP phone videos).
"""

from __future__ import annotations

import dataclasses
import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from PIL import Image, ImageOps, UnidentifiedImageError

from headfit.capture.exif import read_exif_camera
from headfit.core import atomic
from headfit.core.errors import ConfigError, InputError
from headfit.core.log import get_logger

SCHEMA_VERSION = 1
VIDEO_SUFFIXES = {".mp4", ".mov", ".avi", ".m4v", ".mkv"}
IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp"}
# EXIF tag 0x0112; phone photos taken in portrait carry 6 (rotate 90 degrees clockwise).
EXIF_ORIENTATION = 0x0112

log = get_logger()


@dataclass(frozen=True)
class FramesConfig:
    """Parameters of the frames stage (config key `frames`)."""

    n_frames: int = 250  # frames to sample uniformly over the video
    min_frames: int = 30  # fewer decodable frames than this is an error
    # the same for a folder of photos: each is a view of its own, and a set of 20
    # around a head is a capture (one every 30 degrees is the least that closes
    # the orbit)
    min_photos: int = 12
    max_side: int = 0  # resize so the longest side is at most this (0: keep size)
    jpeg_quality: int = 95
    # A video whose decoder stops well before its container's frame count is corrupt
    # or truncated: an error unless allowed, then the decodable part is used.
    allow_truncated: bool = False

    def __post_init__(self) -> None:
        if self.n_frames < 1:
            raise ConfigError(f"frames.n_frames must be at least 1, got {self.n_frames}")
        if min(self.min_frames, self.min_photos) < 1:
            raise ConfigError(
                "frames.min_frames and frames.min_photos must be at least 1, got "
                f"{self.min_frames} and {self.min_photos}"
            )
        if self.max_side < 0:
            raise ConfigError(f"frames.max_side must be 0 (keep) or positive, got {self.max_side}")
        if not 1 <= self.jpeg_quality <= 100:
            raise ConfigError(f"frames.jpeg_quality must be in 1..100, got {self.jpeg_quality}")

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FramesConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ConfigError(f"frames: unknown keys {sorted(unknown)}")
        return cls(**d)


def uniform_indices(total: int, n: int) -> np.ndarray:
    """`min(n, total)` distinct indices spread uniformly over `range(total)`.

    Centred bins, so the first and last frames (often shaky at start and stop) are
    not favoured and the spacing is even.
    """
    if total <= 0:
        return np.zeros(0, dtype=np.int64)
    if n >= total:
        return np.arange(total, dtype=np.int64)
    return np.floor((np.arange(n) + 0.5) * total / n).astype(np.int64)


def _natural_key(path: Path) -> list[Any]:
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", path.name)]


def list_images(folder: Path) -> list[Path]:
    """Image files directly inside `folder`, in natural name order."""
    files = [
        p
        for p in folder.iterdir()
        if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".")
    ]
    return sorted(files, key=_natural_key)


def _resize(image: np.ndarray, max_side: int) -> np.ndarray:
    h, w = image.shape[:2]
    if max_side <= 0 or max(h, w) <= max_side:
        return image
    s = max_side / max(h, w)
    size = (max(1, round(w * s)), max(1, round(h * s)))
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA)


def _write_jpeg(path: Path, image_bgr: np.ndarray, quality: int) -> None:
    if not cv2.imwrite(str(path), image_bgr, [cv2.IMWRITE_JPEG_QUALITY, quality]):
        raise OSError(f"could not write {path}")


# Below these (grey levels, 0-255, on 64-pixel-wide thumbnails) a video has nothing
# to reconstruct: JPEG noise on a flat frame stays under 1.5, and a hand-held video
# moves by far more than 1 level on average between two sampled frames.
BLANK_STD = 3.0
STILL_DIFF = 1.0


def _thumb(image_bgr: np.ndarray) -> np.ndarray:
    h, w = image_bgr.shape[:2]
    grey = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2GRAY)
    return cv2.resize(grey, (64, max(1, round(64 * h / w))), interpolation=cv2.INTER_AREA)


def check_content(source: Path, thumbs: list[np.ndarray]) -> None:
    """Refuse sampled frames that are all blank or all the same picture: SfM would
    fail much later with a less helpful message."""
    stds = [float(t.std()) for t in thumbs]
    if max(stds) < BLANK_STD:
        level = float(np.mean([t.mean() for t in thumbs]))
        raise InputError(
            source,
            f"every sampled frame is blank (one flat colour, mean grey level {level:.0f}: "
            "a black or covered-lens video?)",
        )
    if len(thumbs) >= 2 and len({t.shape for t in thumbs}) == 1:
        diffs = [
            float(np.abs(a.astype(np.float32) - b).mean())
            for a, b in zip(thumbs[:-1], thumbs[1:], strict=True)
        ]
        if max(diffs) < STILL_DIFF:
            raise InputError(
                source,
                "every sampled frame shows the same picture (a still image or a camera that "
                "does not move): headfit needs a video that goes around the head",
            )


def read_upright_image(path: Path) -> tuple[np.ndarray, int]:
    """Decode an image file with its EXIF orientation applied; BGR uint8 and the tag."""
    try:
        with Image.open(path) as im:
            orientation = int(im.getexif().get(EXIF_ORIENTATION, 1))
            upright = ImageOps.exif_transpose(im).convert("RGB")
            rgb = np.asarray(upright)
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise InputError(path, f"not a readable image ({exc})") from exc
    return np.ascontiguousarray(rgb[:, :, ::-1]), orientation


def _sample_folder(folder: Path, cfg: FramesConfig, out_dir: Path) -> dict[str, Any]:
    images = list_images(folder)
    if not images:
        raise InputError(folder, f"folder contains no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
    if len(images) < cfg.min_photos:
        raise InputError(
            folder, f"only {len(images)} images, fewer than frames.min_photos={cfg.min_photos}"
        )
    chosen = uniform_indices(len(images), cfg.n_frames)
    records = []
    source_size = None
    for k, idx in enumerate(chosen):
        image, orientation = read_upright_image(images[idx])
        upright_size = [int(image.shape[1]), int(image.shape[0])]
        source_size = source_size or upright_size
        image = _resize(image, cfg.max_side)
        name = f"{k:04d}.jpg"
        _write_jpeg(out_dir / name, image, cfg.jpeg_quality)
        records.append(
            {
                "_thumb": _thumb(image),
                "file": name,
                "source_index": int(idx),
                "source_file": images[idx].name,
                "exif_orientation": orientation,
                "source_size": upright_size,  # upright, before max_side
                "timestamp_s": None,
                "width": int(image.shape[1]),
                "height": int(image.shape[0]),
                # a photo set may mix cameras, zoom settings and orientations
                "camera": read_exif_camera(images[idx]).record(),
            }
        )
    return {
        "source_type": "images",
        "fps": None,
        "total_frames": len(images),
        "rotation_deg": None,
        "truncated": False,
        "source_size": source_size,
        "frames": records,
    }


def _probe_video(path: Path) -> cv2.VideoCapture:
    cap = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    if not cap.isOpened():
        raise InputError(path, "not a readable video (the decoder could not open it)")
    # Apply the container's rotation metadata (phones record portrait as rotated
    # landscape); OpenCV then also reports the upright width and height.
    cap.set(cv2.CAP_PROP_ORIENTATION_AUTO, 1)
    return cap


def _count_decodable(path: Path) -> int:
    cap = _probe_video(path)
    n = 0
    while cap.grab():
        n += 1
    cap.release()
    return n


def _sample_video(path: Path, cfg: FramesConfig, out_dir: Path) -> dict[str, Any]:
    cap = _probe_video(path)
    fps = float(cap.get(cv2.CAP_PROP_FPS)) or None
    declared = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    rotation = float(cap.get(cv2.CAP_PROP_ORIENTATION_META))
    cap.release()

    # The container's count is usually right; if decoding ends early we recount
    # by decoding (once more) and resample over what is really there.
    total = declared if declared > 0 else _count_decodable(path)
    truncated = False
    for attempt in range(2):
        if total <= 0:
            raise InputError(path, "no decodable frames")
        if total < cfg.min_frames:
            raise InputError(
                path,
                f"only {total} decodable frames, fewer than frames.min_frames={cfg.min_frames}",
            )
        chosen = uniform_indices(total, cfg.n_frames)
        records, decoded, source_size = _decode_chosen(path, chosen, cfg, out_dir, fps)
        if len(records) == len(chosen):
            break
        # The stream ended before the declared count: truncated or corrupt.
        if attempt == 0:
            log.warning("%s: decoder stopped after %d of %d declared frames", path, decoded, total)
        if not cfg.allow_truncated and (total - decoded) > max(2, 0.02 * total):
            raise InputError(
                path,
                f"truncated or corrupt video: decoded {decoded} of {total} frames "
                "(set frames.allow_truncated to use the decodable part)",
            )
        truncated = total - decoded > max(2, 0.02 * total)
        for f in out_dir.iterdir():
            f.unlink()
        total = decoded
    else:  # pragma: no cover - the second pass decodes exactly `decoded` frames
        raise InputError(path, "decoder gave a different number of frames on a second pass")
    return {
        "source_type": "video",
        "fps": fps,
        "total_frames": int(total),
        "declared_frames": int(declared),
        "rotation_deg": rotation,
        "truncated": truncated,
        "source_size": source_size,
        "frames": records,
    }


def _decode_chosen(
    path: Path, chosen: np.ndarray, cfg: FramesConfig, out_dir: Path, fps: float | None
) -> tuple[list[dict[str, Any]], int, list[int] | None]:
    cap = _probe_video(path)
    wanted = {int(i): k for k, i in enumerate(chosen)}
    last = int(chosen[-1])
    records: list[dict[str, Any]] = []
    source_size = None
    idx = -1
    while idx < last:
        if not cap.grab():
            break
        idx += 1
        if idx not in wanted:
            continue
        ok, image = cap.retrieve()
        if not ok or image is None or image.size == 0:
            raise InputError(path, f"frame {idx} could not be decoded")
        source_size = source_size or [int(image.shape[1]), int(image.shape[0])]
        t_ms = cap.get(cv2.CAP_PROP_POS_MSEC)
        image = _resize(image, cfg.max_side)
        k = wanted[idx]
        name = f"{k:04d}.jpg"
        _write_jpeg(out_dir / name, image, cfg.jpeg_quality)
        timestamp = idx / fps if fps else (t_ms / 1000.0 if t_ms > 0 else None)
        records.append(
            {
                "_thumb": _thumb(image),
                "file": name,
                "source_index": idx,
                "timestamp_s": timestamp,
                "width": int(image.shape[1]),
                "height": int(image.shape[0]),
            }
        )
    decoded = idx + 1
    cap.release()
    return records, decoded, source_size


def run(source: Path | str, out_dir: Path | str, cfg: FramesConfig | None = None) -> Path:
    """Sample frames from `source` into `out_dir/frames/` and `out_dir/frames.json`.

    Returns the path of `frames.json`. Raises `InputError` for unusable input, and
    leaves neither output behind in that case.
    """
    cfg = cfg or FramesConfig()
    source = Path(source)
    out_dir = Path(out_dir)
    frames_dir = out_dir / "frames"
    meta_path = out_dir / "frames.json"
    # Stale outputs from an earlier run must not survive a failure of this one.
    atomic.remove(meta_path)
    atomic.remove(frames_dir)

    t0 = time.perf_counter()
    if not source.exists():
        raise InputError(source, "not found")
    if source.is_dir():
        kind = "images"
    elif source.suffix.lower() in VIDEO_SUFFIXES:
        kind = "video"
    elif source.suffix.lower() in IMAGE_SUFFIXES:
        raise InputError(source, "a single image; give a video or a folder of images")
    else:
        raise InputError(
            source, f"unsupported file type {source.suffix!r} (videos: {sorted(VIDEO_SUFFIXES)})"
        )
    if kind == "video" and source.stat().st_size == 0:
        raise InputError(source, "empty file")

    with atomic.atomic_dir(frames_dir) as tmp_dir:
        if kind == "images":
            record = _sample_folder(source, cfg, tmp_dir)
        else:
            record = _sample_video(source, cfg, tmp_dir)
        check_content(source, [r.pop("_thumb") for r in record["frames"]])
    n = len(record["frames"])
    if n < cfg.n_frames:
        log.info(
            "%s: %d frames available, took all of them (asked for %d)", source, n, cfg.n_frames
        )
    record.update(
        schema_version=SCHEMA_VERSION,
        source=str(source.resolve()),
        n_requested=cfg.n_frames,
        n_frames=n,
        config=dataclasses.asdict(cfg),
    )
    atomic.write_json(meta_path, record)
    log.info("%s: wrote %d frames in %.1f s", source, n, time.perf_counter() - t0)
    return meta_path


def load(out_dir: Path | str) -> dict[str, Any]:
    """The `frames.json` record of a finished frames stage."""
    return atomic.read_json(Path(out_dir) / "frames.json")
