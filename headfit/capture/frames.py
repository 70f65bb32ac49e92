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
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from headfit.capture import photos
from headfit.capture.exif import read_exif_camera
from headfit.capture.frames_config import FramesConfig
from headfit.core import atomic
from headfit.core.errors import InputError
from headfit.core.log import get_logger

SCHEMA_VERSION = 1
VIDEO_SUFFIXES = {".mp4", ".mov", ".avi", ".m4v", ".mkv"}
IMAGE_SUFFIXES = photos.PHOTO_SUFFIXES

log = get_logger()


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


def sample_indices(pts_s: np.ndarray | None, total: int, n: int) -> np.ndarray:
    """The frames to take: uniform in time. At a constant frame rate that is
    `uniform_indices` (the same frames exactly); at a variable one (a phone lowers
    its rate in dim light) each of n centred time bins takes the last frame shown by
    its centre, so a stretch recorded at twice the rate does not get twice the
    frames. Without presentation times for every frame: `uniform_indices`."""
    if pts_s is None or len(pts_s) != total or n >= total or total < 3:
        return uniform_indices(total, n)
    steps = np.diff(pts_s)
    step = float(np.median(steps))
    if step <= 0 or np.abs(steps - step).max() <= 0.01 * step:  # constant rate
        return uniform_indices(total, n)
    t = (np.arange(n) + 0.5) * (float(pts_s[-1]) + step) / n
    idx = np.searchsorted(pts_s, t + 1e-6 * step, side="right") - 1
    return np.unique(np.clip(idx, 0, total - 1)).astype(np.int64)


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


def readable_images(folder: Path) -> tuple[list[Path], list[tuple[Path, str]]]:
    """The photos of `folder` that decode, and the others with why not: the rule that
    `headfit samples init` applies too, so a sheet it writes never names a folder the
    frames stage then refuses over one bad photo."""
    good, bad = [], []
    for p in list_images(folder):
        why = photos.problem(p)
        if why:
            bad.append((p, why))
        else:
            good.append(p)
    return good, bad


def photo_side(cfg: FramesConfig) -> int:
    """The long side photos are read at (0: their own)."""
    sides = [s for s in (cfg.max_side, cfg.max_photo_side) if s > 0]
    return min(sides) if sides else 0


_resize = photos.resize_to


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


def _other_files(folder: Path) -> list[Path]:
    return sorted(
        p
        for p in folder.iterdir()
        if p.is_file() and not p.name.startswith(".") and p.suffix.lower() not in IMAGE_SUFFIXES
    )


def _sample_folder(folder: Path, cfg: FramesConfig, out_dir: Path) -> dict[str, Any]:
    listed = list_images(folder)
    if not listed:
        others = _other_files(folder)
        hint = f"; it holds {', '.join(p.name for p in others[:3])}" if others else ""
        raise InputError(
            folder,
            f"folder contains no images ({', '.join(sorted(IMAGE_SUFFIXES))}){hint}",
        )
    for p in _other_files(folder):
        log.warning("%s: not read (not a photo format: %s)", p, ", ".join(sorted(IMAGE_SUFFIXES)))
    images, bad = readable_images(folder)
    for p, why in bad:
        log.warning("skipped %s: %s", p, why)
    if len(images) < cfg.min_photos:
        also = f" ({len(bad)} more unreadable, named above)" if bad else ""
        raise InputError(
            folder,
            f"only {len(images)} readable images{also}, fewer than "
            f"frames.min_photos={cfg.min_photos}",
        )
    chosen = uniform_indices(len(images), cfg.n_frames)
    records = []
    source_size = None
    side = photo_side(cfg)
    for k, idx in enumerate(chosen):
        photo = photos.read_photo(images[idx], side)
        image, orientation = photo.bgr, photo.orientation
        upright_size = list(photo.upright_size)
        source_size = source_size or upright_size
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
        "skipped": [{"file": p.name, "problem": why} for p, why in bad],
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


@dataclass(frozen=True)
class StreamInfo:
    """What the container says of a video's first video stream, read by demuxing its
    packets (one per frame; nothing is decoded)."""

    declared: int  # the container's frame index (mp4, mov), else the packets counted
    packets: int
    pts_s: np.ndarray | None  # (packets,) presentation times (s) from the first frame
    transfer: str | None  # "hlg" | "pq" for HDR video, None for SDR
    pix_fmt: str


def probe_stream(path: Path) -> StreamInfo:
    """Frame count and presentation times from the stream itself, not duration x fps
    (phones record variable frame rate: a VFR mkv of 80 frames declares 118 that way)."""
    import av

    from headfit.capture.hdr import transfer_of

    try:
        with av.open(str(path)) as container:
            if not container.streams.video:
                raise InputError(path, "not a readable video (no video stream)")
            stream = container.streams.video[0]
            ticks = []
            for packet in container.demux(stream):
                if packet.size == 0:  # the demuxer's end-of-stream marker
                    continue
                ticks.append(packet.pts if packet.pts is not None else packet.dts)
            tb = float(stream.time_base) if stream.time_base else 0.0
            ctx = stream.codec_context
            pix_fmt = ctx.pix_fmt or ""
            declared = int(stream.frames or 0)
            trc = ctx.color_trc
        if trc in (None, 2):  # unspecified by the container (Matroska): the stream's own
            with av.open(str(path)) as container:
                stream = container.streams.video[0]
                first = next(container.decode(stream), None)
                trc = first.color_trc if first is not None else trc
        transfer = transfer_of(trc)
    except InputError:
        raise
    except (av.FFmpegError, OSError, ValueError) as exc:
        raise InputError(path, f"not a readable video ({exc})") from exc
    pts = None
    if ticks and tb > 0 and all(t is not None for t in ticks):
        t = np.sort(np.asarray(ticks, np.float64))
        pts = (t - t[0]) * tb
    return StreamInfo(declared or len(ticks), len(ticks), pts, transfer, pix_fmt)


def _sample_video(path: Path, cfg: FramesConfig, out_dir: Path) -> dict[str, Any]:
    cap = _probe_video(path)
    fps = float(cap.get(cv2.CAP_PROP_FPS)) or None
    rotation = float(cap.get(cv2.CAP_PROP_ORIENTATION_META))
    cap.release()
    info = probe_stream(path)
    if info.transfer:
        log.info(
            "%s: HDR video (%s, %s), tone-mapped to SDR", path, info.transfer.upper(), info.pix_fmt
        )

    # The container's count is usually right; if decoding ends early we resample
    # over what is really there.
    total = info.declared
    truncated = False
    for attempt in range(2):
        if total <= 0:
            raise InputError(path, "no decodable frames")
        if total < cfg.min_frames:
            raise InputError(
                path,
                f"only {total} decodable frames, fewer than frames.min_frames={cfg.min_frames}",
            )
        chosen = sample_indices(info.pts_s, total, cfg.n_frames)
        decode = _decode_chosen_hdr if info.transfer else _decode_chosen
        records, decoded, source_size = decode(path, chosen, cfg, out_dir, info, rotation)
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
        "declared_frames": int(info.declared),
        "rotation_deg": rotation,
        "truncated": truncated,
        "source_size": source_size,
        # HDR (HLG or PQ) frames were tone-mapped to SDR (headfit.capture.hdr)
        "hdr": {"transfer": info.transfer, "pix_fmt": info.pix_fmt, "tone_mapped": True}
        if info.transfer
        else None,
        "frames": records,
    }


def _timestamp(info: StreamInfo, idx: int, fps: float | None) -> float | None:
    """The frame's presentation time (s from the first frame)."""
    if info.pts_s is not None and idx < len(info.pts_s):
        return round(float(info.pts_s[idx]), 6)
    return idx / fps if fps else None


def _frame_record(
    image: np.ndarray, k: int, idx: int, cfg: FramesConfig, out_dir: Path, t: float | None
) -> dict[str, Any]:
    image = _resize(image, cfg.max_side)
    name = f"{k:04d}.jpg"
    _write_jpeg(out_dir / name, image, cfg.jpeg_quality)
    return {
        "_thumb": _thumb(image),
        "file": name,
        "source_index": idx,
        "timestamp_s": t,
        "width": int(image.shape[1]),
        "height": int(image.shape[0]),
    }


def _take(
    frames: Iterator[tuple[int, Callable[[], np.ndarray]]],
    chosen: np.ndarray,
    cfg: FramesConfig,
    out_dir: Path,
    info: StreamInfo,
    fps: float | None,
) -> tuple[list[dict[str, Any]], int, list[int] | None]:
    """Write the chosen frames of a decoder's (index, image getter) sequence; the
    records, how many frames were decoded, and the first frame's size."""
    wanted = {int(i): k for k, i in enumerate(chosen)}
    last = int(chosen[-1])
    records: list[dict[str, Any]] = []
    source_size = None
    idx = -1
    for idx, get in frames:
        if idx in wanted:
            image = get()
            source_size = source_size or [int(image.shape[1]), int(image.shape[0])]
            t = _timestamp(info, idx, fps)
            records.append(_frame_record(image, wanted[idx], idx, cfg, out_dir, t))
        if idx >= last:
            break
    return records, idx + 1, source_size


def _opencv_frames(path: Path) -> Iterator[tuple[int, Callable[[], np.ndarray]]]:
    """Every frame grabbed in order; only those asked for are retrieved and converted."""
    cap = _probe_video(path)

    def retrieve(idx: int) -> np.ndarray:
        ok, image = cap.retrieve()
        if not ok or image is None or image.size == 0:
            raise InputError(path, f"frame {idx} could not be decoded")
        return image

    try:
        idx = -1
        while cap.grab():
            idx += 1
            yield idx, lambda i=idx: retrieve(i)
    finally:
        cap.release()


def _decode_chosen(
    path: Path,
    chosen: np.ndarray,
    cfg: FramesConfig,
    out_dir: Path,
    info: StreamInfo,
    rotation: float,
) -> tuple[list[dict[str, Any]], int, list[int] | None]:
    cap = _probe_video(path)
    fps = float(cap.get(cv2.CAP_PROP_FPS)) or None
    cap.release()
    return _take(_opencv_frames(path), chosen, cfg, out_dir, info, fps)


def _rotate(image: np.ndarray, rotation: float) -> np.ndarray:
    """Turn a decoded frame upright as OpenCV does for its CAP_PROP_ORIENTATION_META."""
    r = int(round(rotation)) % 360
    codes = {90: cv2.ROTATE_90_CLOCKWISE, 180: cv2.ROTATE_180, 270: cv2.ROTATE_90_COUNTERCLOCKWISE}
    return cv2.rotate(image, codes[r]) if r in codes else image


def _decode_chosen_hdr(
    path: Path,
    chosen: np.ndarray,
    cfg: FramesConfig,
    out_dir: Path,
    info: StreamInfo,
    rotation: float,
) -> tuple[list[dict[str, Any]], int, list[int] | None]:
    """The chosen frames of an HDR video, decoded at full bit depth (PyAV) and
    tone-mapped to SDR (OpenCV's decoder would hand over the HLG or PQ signal as if
    it were SDR)."""
    import av

    from headfit.capture.hdr import frame_to_sdr_bgr

    seen = [-1]

    def decoded() -> Iterator[tuple[int, Callable[[], np.ndarray]]]:
        try:
            with av.open(str(path)) as container:
                stream = container.streams.video[0]
                stream.thread_type = "NONE"  # the rule's one thread; the same frame order
                for idx, frame in enumerate(container.decode(stream)):
                    seen[0] = idx
                    yield idx, lambda f=frame: _rotate(frame_to_sdr_bgr(f, info.transfer), rotation)
        except av.FFmpegError as exc:
            log.warning("%s: decoder stopped at frame %d (%s)", path, seen[0] + 1, exc)

    return _take(decoded(), chosen, cfg, out_dir, info, None)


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
