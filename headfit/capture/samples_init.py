"""`headfit samples init DIR`: a sample sheet from a folder of captures.

The folder layout gives the ids:

- a video file or a folder of photos directly in DIR is one video of the subject
  named after DIR (`livia/pass1/` -> subject `livia`, video `pass1`);
- a folder of DIR that holds videos or photo folders (but no photos of its own) is
  a subject (`cohort/p01/visit1.mp4` -> subject `p01`, video `visit1`).

A folder named `masks` (or whose images all end in `_mask`) is not a video: it
becomes the `masks` column of every photo folder beside it that has a mask for
one of its photos (`NAME_mask.png` or `NAME.png`, as `headfit.masks` reads them).

Everything else is skipped and reported with the reason: other files, empty
folders, unreadable videos, names that cannot be ids. An unreadable photo (empty,
truncated, not an image) is named with the reason, and its folder is written all
the same when enough readable photos remain (`frames.min_photos`): the frames stage
skips exactly those photos, with the same words (one rule,
`headfit.capture.frames.readable_images`). Paths in the sheet are absolute, so the
sheet works from any folder.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field
from pathlib import Path

from headfit.capture.samples import ID_PATTERN
from headfit.core.errors import InputError
from headfit.core.log import get_logger

log = get_logger()


@dataclass
class Found:
    rows: list[dict[str, str]] = field(default_factory=list)
    skipped: list[tuple[Path, str]] = field(default_factory=list)


def _suffixes() -> tuple[set[str], set[str]]:
    from headfit.capture.frames import IMAGE_SUFFIXES, VIDEO_SUFFIXES

    return VIDEO_SUFFIXES, IMAGE_SUFFIXES


def _visible(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if not p.name.startswith("."))


def _images(folder: Path) -> list[Path]:
    _, images = _suffixes()
    return [p for p in _visible(folder) if p.is_file() and p.suffix.lower() in images]


def _is_masks(folder: Path) -> bool:
    imgs = _images(folder)
    return folder.name.lower() == "masks" or (
        bool(imgs) and all(p.stem.endswith("_mask") for p in imgs)
    )


def _video_readable(path: Path) -> str | None:
    """None if OpenCV decodes a frame of the video, else why not."""
    import cv2

    cap = cv2.VideoCapture(str(path))
    try:
        ok = cap.isOpened() and cap.read()[0]
    finally:
        cap.release()
    return None if ok else "not a readable video (no frame decodes)"


def _safe_id(name: str) -> bool:
    return bool(ID_PATTERN.match(name))


def _add_video(found: Found, subject: str, path: Path, masks: list[Path], min_photos: int) -> None:
    videos, _ = _suffixes()
    video = path.stem if path.is_file() else path.name
    if not _safe_id(video):
        found.skipped.append((path, f"{video!r} cannot be a video id (letters, digits, _ - .)"))
        return
    if path.is_file():
        why = _video_readable(path)
        if why:
            found.skipped.append((path, why))
            return
        found.rows.append({"subject": subject, "video": video, "path": str(path.resolve())})
        return
    from headfit.capture.frames import readable_images

    good, bad = readable_images(path)
    found.skipped.extend(bad)
    if not good:
        found.skipped.append((path, "no readable photos in the folder"))
        return
    if len(good) < min_photos:
        found.skipped.append(
            (path, f"only {len(good)} readable photos, fewer than frames.min_photos={min_photos}")
        )
        return
    row = {"subject": subject, "video": video, "path": str(path.resolve())}
    from headfit.capture.masks import find_mask

    for m in masks:
        if any(find_mask(m, p.name) for p in good):
            row["masks"] = str(m.resolve())
            break
    found.rows.append(row)


def _scan_level(found: Found, folder: Path, subject: str, min_photos: int) -> list[Path]:
    """Videos and photo folders directly in `folder`, as videos of `subject`; returns
    the subfolders left over (candidate subject folders)."""
    videos, images = _suffixes()
    entries = _visible(folder)
    masks = [p for p in entries if p.is_dir() and _is_masks(p)]
    rest = []
    for p in entries:
        if p in masks:
            continue
        if p.is_file():
            if p.suffix.lower() in videos:
                _add_video(found, subject, p, masks, min_photos)
            elif p.suffix.lower() not in images:  # photos loose in DIR: see run()
                found.skipped.append((p, "not a video or a folder of photos"))
        elif p.is_dir():
            if _images(p):
                _add_video(found, subject, p, masks, min_photos)
            else:
                rest.append(p)
    return rest


def scan(root: Path | str, min_photos: int = 12) -> Found:
    """Every video and photo folder under `root` (see the module docstring)."""
    root = Path(root)
    if not root.is_dir():
        raise InputError(root, "not a folder")
    found = Found()
    if _images(root):
        found.skipped.append(
            (root, "photos directly in the folder: put each capture in its own folder")
        )
    subject = root.resolve().name
    for sub in _scan_level(found, root, subject, min_photos):
        if not _safe_id(sub.name):
            found.skipped.append(
                (sub, f"{sub.name!r} cannot be a subject id (letters, digits, _ - .)")
            )
            continue
        n = len(found.rows)
        for deeper in _scan_level(found, sub, sub.name, min_photos):
            found.skipped.append((deeper, "no photos or videos in it at the expected depth"))
        if len(found.rows) == n:
            found.skipped.append((sub, "no videos or photo folders in it"))
    if subject and not _safe_id(subject) and any(r["subject"] == subject for r in found.rows):
        raise InputError(
            root,
            f"its name {subject!r} would be the subject id and cannot be one (letters, "
            "digits, _ - .): rename the folder or put the captures in a subject folder",
        )
    return found


def write_sheet(found: Found, out: Path | str) -> None:
    from headfit.core import atomic

    cols = ["subject", "video", "path"]
    if any("masks" in r for r in found.rows):
        cols.append("masks")
    buf = io.StringIO()
    w = csv.DictWriter(buf, cols, delimiter="\t", lineterminator="\n", restval="")
    w.writeheader()
    w.writerows(found.rows)
    out = Path(out)
    with atomic.atomic_file(out, out.suffix) as tmp:
        tmp.write_text(buf.getvalue())


def run(root: Path | str, out: Path | str, min_photos: int = 12) -> Found:
    """Scan `root`, write the sheet to `out` and report what was skipped; an empty
    result is an error naming the folder. `min_photos` is the frames stage's
    `frames.min_photos`: a folder with fewer readable photos is not written."""
    found = scan(root, min_photos)
    seen: set[tuple[str, str]] = set()
    kept = []
    for r in found.rows:
        key = (r["subject"], r["video"])
        if key in seen:
            found.skipped.append((Path(r["path"]), f"a second video {key[0]}/{key[1]}"))
            continue
        seen.add(key)
        kept.append(r)
    found.rows = kept
    for path, why in found.skipped:
        log.warning("skipped %s: %s", path, why)
    if not found.rows:
        raise InputError(root, "no videos or photo folders found (see the skipped items above)")
    write_sheet(found, out)
    log.info(
        "%s: %d videos of %d subjects -> %s",
        root,
        len(found.rows),
        len({r["subject"] for r in found.rows}),
        out,
    )
    return found
