"""A photo's camera from its EXIF: make, model, focal length, and a focal prior in pixels.

SfM starts each camera from a focal length in pixels; a good start matters for a
photo set, whose views are far apart. The prior comes from, in this order:

1. `FocalLengthIn35mmFilm` (phones write it): f_px = f35 / 36 mm * long side;
2. `FocalLength` (mm) with the sensor width of the EXIF make and model, looked up in
   `data/sensor_widths.csv` (the manufacturers' specifications): f_px = f / width *
   long side. Canon and Nikon DSLRs write no 35 mm equivalent;
3. `FocalLength` with the sensor width from `FocalPlaneXResolution` and the image
   width the camera wrote (`PixelXDimension`): the same formula. (COLMAP's own EXIF
   reader multiplies FocalLength by FocalPlaneXResolution, which is wrong by the
   downscaling factor on resized photos: 4109 px instead of 2092 on Livia's 2592 px
   copies of 5184 px originals.)
4. none: the sfm stage uses `sfm.focal_factor` times the long side.

Sizes are those of the frame as written by the frames stage (upright, after
`max_side`), so the prior does not depend on the photo's orientation.
"""

from __future__ import annotations

import csv
import functools
import re
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from headfit.capture.photos import open_photo
from headfit.core.errors import InputError

EXIF_IFD = 0x8769
MAKE, MODEL = 0x010F, 0x0110
FOCAL_LENGTH = 0x920A
FOCAL_35MM = 0xA405
FOCAL_PLANE_X_RES, FOCAL_PLANE_UNIT = 0xA20E, 0xA210
PIXEL_X_DIM, PIXEL_Y_DIM = 0xA002, 0xA003
# FocalPlaneResolutionUnit: 2 inch, 3 centimetre, 4 millimetre, 5 micrometre
UNIT_MM = {2: 25.4, 3: 10.0, 4: 1.0, 5: 0.001}


@dataclass(frozen=True)
class ExifCamera:
    """What a photo's EXIF says about its camera (None: not written)."""

    make: str | None = None
    model: str | None = None
    focal_mm: float | None = None
    focal_35mm: float | None = None
    sensor_width_mm: float | None = None  # from the table or the focal plane resolution
    sensor_source: str | None = None  # "table" | "focal_plane"

    def record(self) -> dict[str, Any]:
        return asdict(self)

    @property
    def key(self) -> str:
        """What identifies the camera and lens setting (frames with the same key and
        size share one SfM camera)."""
        return f"{self.make or ''}|{self.model or ''}|{self.focal_mm or ''}|{self.focal_35mm or ''}"


def _norm(text: str) -> str:
    return re.sub(r"[^0-9a-z]", "", text.lower())


def _table_key(make: str, model: str) -> tuple[str, str]:
    brand = _norm(make.split()[0]) if make.split() else ""
    m = _norm(model)
    if brand and m.startswith(brand):
        m = m[len(brand) :]
    return brand, m


@functools.lru_cache(maxsize=1)
def sensor_table() -> dict[tuple[str, str], float]:
    """(brand, model) -> sensor width (mm), from `data/sensor_widths.csv`."""
    text = resources.files("headfit").joinpath("data/sensor_widths.csv").read_text()
    rows = csv.DictReader(line for line in text.splitlines() if not line.startswith("#"))
    return {_table_key(r["make"], r["model"]): float(r["sensor_width_mm"]) for r in rows}


def sensor_width_mm(make: str | None, model: str | None) -> float | None:
    if not make or not model:
        return None
    return sensor_table().get(_table_key(make, model))


def _num(value: Any) -> float | None:
    try:
        v = float(value)
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return v if v > 0 else None


def _text(value: Any) -> str | None:
    if value is None:
        return None
    if isinstance(value, bytes):
        value = value.decode("ascii", "ignore")
    s = str(value).strip("\x00 ").strip()
    return s or None


def read_exif_camera(path: Path | str) -> ExifCamera:
    """The camera of one photo (empty when it has no EXIF or is not readable)."""
    try:
        with open_photo(path) as im:
            exif = im.getexif()
            sub = exif.get_ifd(EXIF_IFD)
    except (InputError, OSError, SyntaxError, ValueError):
        return ExifCamera()
    make, model = _text(exif.get(MAKE)), _text(exif.get(MODEL))
    focal = _num(sub.get(FOCAL_LENGTH))
    f35 = _num(sub.get(FOCAL_35MM))
    width = sensor_width_mm(make, model)
    source = "table" if width else None
    if width is None:
        res = _num(sub.get(FOCAL_PLANE_X_RES))
        unit = UNIT_MM.get(int(sub.get(FOCAL_PLANE_UNIT, 2) or 2))
        dims = [_num(sub.get(PIXEL_X_DIM)), _num(sub.get(PIXEL_Y_DIM))]
        long_px = max((d for d in dims if d), default=None)
        # pixels per unit over the sensor's long side as the camera wrote it
        if res and unit and long_px:
            width = long_px / res * unit
            source = "focal_plane"
    return ExifCamera(make, model, focal, f35, round(width, 3) if width else None, source)


def focal_prior_px(cam: ExifCamera | dict[str, Any], width: int, height: int) -> tuple[float, str]:
    """The focal length (px) a frame of `width` x `height` starts from, and where it
    came from ("focal_35mm", "focal_mm_table", "focal_mm_focal_plane"); (0, "none")
    without usable EXIF."""
    c = cam if isinstance(cam, ExifCamera) else ExifCamera(**cam)
    long_side = float(max(width, height))
    if c.focal_35mm:
        return c.focal_35mm / 36.0 * long_side, "focal_35mm"
    if c.focal_mm and c.sensor_width_mm:
        return c.focal_mm / c.sensor_width_mm * long_side, f"focal_mm_{c.sensor_source}"
    return 0.0, "none"
