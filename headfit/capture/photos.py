"""Photos as phones and cameras write them: one reader for every stage that opens one.

- Formats: JPEG, PNG, TIFF, BMP, AVIF (Pillow's own reader), and HEIC/HEIF (iPhones'
  default since 2017) through pillow-heif, which registers itself with Pillow here.
- Orientation: the EXIF orientation tag, applied (the upright photo). The HEIF
  decoder applies the file's rotation itself and resets the tag to 1; the tag the
  camera wrote is kept in `original_orientation`, so `orientation` always says how the
  stored pixel grid (the sensor's, which masks are drawn in) turns upright.
- Size: a photo is resized to `max_side` with area averaging; a JPEG of more than
  `DRAFT_PIXELS` (50 MP) is first decoded reduced (JPEG's DCT scaling) to the
  smallest size that holds twice `max_side`.
  Pillow refuses photos over about 179 MP as decompression bombs (a guard for
  untrusted web input); a capture's photos are the user's own, so that guard is
  replaced by `MAX_PHOTO_PIXELS` (1000 MP, five times a 200 MP phone sensor).
- Bit depth: 16-bit and 32-bit greyscale (PNG, TIFF) are scaled to 8 bits, not
  clipped; greyscale, palette, CMYK and alpha images become RGB.

`problem(path)` is the one test of readability that `headfit samples init` and the
frames stage share: a photo it names is skipped by both, with the same words.
"""

from __future__ import annotations

import threading
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pillow_heif
from PIL import Image, ImageOps, UnidentifiedImageError

from headfit.core.errors import InputError

pillow_heif.register_heif_opener()

PHOTO_SUFFIXES = {".jpg", ".jpeg", ".png", ".tif", ".tiff", ".bmp", ".heic", ".heif", ".avif"}
EXIF_ORIENTATION = 0x0112
MAX_PHOTO_PIXELS = 1_000_000_000
# Above this a JPEG is decoded reduced (a 200 MP photo is 600 MB as RGB in full)
DRAFT_PIXELS = 50_000_000
# Pillow's decoders raise these for a broken or truncated file
_READ_ERRORS = (UnidentifiedImageError, OSError, SyntaxError, ValueError, EOFError)
_LIMIT_LOCK = threading.Lock()


def _why(exc: BaseException) -> str:
    text = " ".join(str(exc).split())  # decoders' messages may span lines
    return (
        f"not a readable image ({type(exc).__name__}: {text})"
        if text
        else (f"not a readable image ({type(exc).__name__})")
    )


@contextmanager
def _pillow_limit() -> Iterator[None]:
    """Pillow's pixel guard lifted to MAX_PHOTO_PIXELS while a photo is opened (Pillow
    keeps it in a module attribute: changed under a lock and restored)."""
    with _LIMIT_LOCK:
        before = Image.MAX_IMAGE_PIXELS
        Image.MAX_IMAGE_PIXELS = MAX_PHOTO_PIXELS
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", Image.DecompressionBombWarning)
                yield
        finally:
            Image.MAX_IMAGE_PIXELS = before


@contextmanager
def open_photo(path: Path | str) -> Iterator[Image.Image]:
    """The photo opened by Pillow (lazily: pixels are decoded on first use), or an
    `InputError` naming the file and the problem."""
    path = Path(path)
    try:
        if path.stat().st_size == 0:
            raise InputError(path, "not a readable image (empty file)")
        with _pillow_limit(), Image.open(path) as im:
            w, h = im.size
            if w * h > MAX_PHOTO_PIXELS:
                raise InputError(
                    path,
                    f"{w}x{h} pixels ({w * h / 1e6:.0f} MP), more than headfit reads "
                    f"({MAX_PHOTO_PIXELS / 1e6:.0f} MP)",
                )
            yield im
    except InputError:
        raise
    except _READ_ERRORS as exc:
        raise InputError(path, _why(exc)) from exc


def orientation_of(im: Image.Image) -> int:
    """How the stored pixel grid turns upright (EXIF orientation 1-8)."""
    if "original_orientation" in im.info:  # HEIF: decoded upright already
        return int(im.info.get("original_orientation") or 1)
    try:
        return int(im.getexif().get(EXIF_ORIENTATION, 1) or 1)
    except (TypeError, ValueError):
        return 1


def problem(path: Path | str) -> str | None:
    """Why a photo cannot be read (one line), or None: it opens and its pixels decode."""
    try:
        with open_photo(path) as im:
            if im.format == "JPEG":  # every block decodes at 1/8 scale too, 8x faster
                im.draft("RGB", (max(1, im.width // 8), max(1, im.height // 8)))
            im.load()
    except InputError as exc:
        return exc.problem
    except _READ_ERRORS as exc:  # a decoder error raised while loading
        return _why(exc)
    return None


@dataclass(frozen=True)
class Photo:
    bgr: np.ndarray  # (H, W, 3) uint8, upright, at most max_side on its long side
    orientation: int  # EXIF orientation of the stored grid
    upright_size: tuple[int, int]  # (width, height) of the full-size upright photo


def _to_rgb8(im: Image.Image) -> np.ndarray:
    """(H, W, 3) uint8 RGB of any Pillow mode, high bit depths scaled, not clipped."""
    if im.mode in ("I;16", "I;16L", "I;16B", "I;16N", "I", "F"):
        a = np.asarray(im).astype(np.float64)
        # 16-bit greyscale spans 0-65535; 32-bit integer images as PNG and TIFF
        # readers give them hold 16-bit data too unless their values say otherwise
        top = 65535.0 if im.mode.startswith("I;16") or a.max() <= 65535 else float(a.max())
        if im.mode == "F" and a.max() <= 1.0:
            top = 1.0
        g = np.clip(np.round(a / top * 255.0), 0, 255).astype(np.uint8)
        return np.repeat(g[:, :, None], 3, axis=2)
    if im.mode in ("RGBA", "LA", "PA") or (im.mode == "P" and "transparency" in im.info):
        # a cut-out: composite on black rather than show the hidden colours
        rgba = im.convert("RGBA")
        a = np.asarray(rgba).astype(np.float32)
        return np.round(a[:, :, :3] * (a[:, :, 3:] / 255.0)).astype(np.uint8)
    return np.asarray(im.convert("RGB"))


def resize_to(image: np.ndarray, max_side: int) -> np.ndarray:
    """`image` shrunk (area averaging) so its long side is at most `max_side` (0: kept)."""
    h, w = image.shape[:2]
    if max_side <= 0 or max(h, w) <= max_side:
        return image
    s = max_side / max(h, w)
    size = (max(1, round(w * s)), max(1, round(h * s)))
    return cv2.resize(image, size, interpolation=cv2.INTER_AREA)


def read_photo(path: Path | str, max_side: int = 0) -> Photo:
    """Decode a photo upright, at most `max_side` px on its long side (0: full size)."""
    path = Path(path)
    with open_photo(path) as im:
        orientation = orientation_of(im)
        w, h = im.size
        turned = orientation in (5, 6, 7, 8) and "original_orientation" not in im.info
        upright = (h, w) if turned else (w, h)
        try:
            if max_side > 0 and w * h > DRAFT_PIXELS and im.format == "JPEG":
                # JPEG decodes at 1/2, 1/4 or 1/8 scale: the smallest that still holds
                # twice max_side, so the area resize below averages as it does for
                # the others (smaller photos decode whole: the same pixels as ever)
                s = 2 * max_side / max(w, h)
                im.draft("RGB", (max(1, int(np.ceil(w * s))), max(1, int(np.ceil(h * s)))))
            im = ImageOps.exif_transpose(im)  # a no-op on HEIF (its tag is reset to 1)
            rgb = _to_rgb8(im)
        except _READ_ERRORS as exc:
            raise InputError(path, _why(exc)) from exc
    bgr = np.ascontiguousarray(resize_to(rgb, max_side)[:, :, ::-1])
    return Photo(bgr, orientation, (int(upright[0]), int(upright[1])))
