"""Small media files made inside the tests (no binary fixtures in the repo)."""

from __future__ import annotations

import subprocess
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

# A frame's index is written into it as a row of black/white cells (12 bits), so a
# test can tell which source frame a sampled JPEG came from.
CODE_BITS = 12
CELL = 16


def coded_frame(index: int, width: int = 320, height: int = 240) -> np.ndarray:
    """BGR frame: grey background, a white marker in the top-left corner, the
    index as binary cells along the middle row, and a bar in the lower quarter that
    moves with the index (so frames differ as a moving camera's do)."""
    img = np.full((height, width, 3), 96, np.uint8)
    img[:CELL, :CELL] = 255  # orientation marker: top-left
    bw, bh = width // 8, height // 8
    x = (index * 11) % (width - bw)
    img[3 * height // 4 : 3 * height // 4 + bh, x : x + bw] = 200
    y0 = height // 2 - CELL // 2
    for b in range(CODE_BITS):
        value = 255 if (index >> b) & 1 else 0
        img[y0 : y0 + CELL, CELL * (b + 2) : CELL * (b + 3)] = value
    return img


def decode_index(img: np.ndarray) -> int:
    h = img.shape[0]
    y = h // 2
    grey = img.mean(axis=2) if img.ndim == 3 else img
    bits = [grey[y, CELL * (b + 2) + CELL // 2] > 128 for b in range(CODE_BITS)]
    return sum(1 << b for b, on in enumerate(bits) if on)


def write_video(path: Path, n: int, width: int = 320, height: int = 240, fps: float = 30) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
    assert writer.isOpened()
    for i in range(n):
        writer.write(coded_frame(i, width, height))
    writer.release()
    return path


def ffmpeg_exe() -> str:
    import imageio_ffmpeg

    return imageio_ffmpeg.get_ffmpeg_exe()


def ffmpeg_quiet() -> list[str]:
    """`ffmpeg -y -loglevel error`, the start of every command here."""
    return [ffmpeg_exe(), "-y", "-loglevel", "error"]


def with_display_rotation(src: Path, dst: Path, degrees_ccw: int) -> Path:
    """Copy `src` with a container display matrix, as phones write for portrait video."""
    subprocess.run(
        [
            *ffmpeg_quiet(),
            "-display_rotation",
            str(degrees_ccw),
            "-i",
            str(src),
            "-c",
            "copy",
            str(dst),
        ],
        check=True,
    )
    return dst


def write_exif_image(path: Path, rgb_upright: np.ndarray, orientation: int) -> None:
    """Store an upright picture the way a camera does: pixels as the sensor saw them
    plus the EXIF Orientation tag that undoes it."""
    im = Image.fromarray(rgb_upright)
    # Inverse of the transpose that EXIF orientation `o` asks a viewer to apply.
    stored = {
        1: im,
        3: im.transpose(Image.Transpose.ROTATE_180),
        6: im.transpose(Image.Transpose.ROTATE_90),  # viewer rotates 90 deg clockwise
        8: im.transpose(Image.Transpose.ROTATE_270),
    }[orientation]
    exif = Image.Exif()
    exif[0x0112] = orientation
    stored.save(path, exif=exif.tobytes(), quality=95)


def write_heic(path: Path, rgb_upright: np.ndarray, orientation: int = 1, **exif_ifd) -> None:
    """An iPhone-style HEIC photo (pillow-heif's x265 encoder): the upright picture
    stored as `write_exif_image` stores it, with the EXIF orientation and any Exif
    sub-IFD tags given (e.g. 0xA405, the 35 mm focal length)."""
    import pillow_heif

    pillow_heif.register_heif_opener()
    im = Image.fromarray(rgb_upright)
    stored = {
        1: im,
        3: im.transpose(Image.Transpose.ROTATE_180),
        6: im.transpose(Image.Transpose.ROTATE_90),
        8: im.transpose(Image.Transpose.ROTATE_270),
    }[orientation]
    exif = Image.Exif()
    exif[0x0112] = orientation
    exif[0x010F], exif[0x0110] = "Apple", "iPhone 12"
    for tag, value in exif_ifd.items():
        exif.get_ifd(0x8769)[int(tag, 16) if isinstance(tag, str) else tag] = value
    stored.save(path, format="HEIF", exif=exif.tobytes(), quality=95)


def write_vfr_mkv(path: Path, n_start: int = 40, seconds: float = 4.0) -> Path:
    """A variable-frame-rate video (Matroska, mp4 or mov by `path`'s suffix): 30 fps
    for its first `n_start` frames, then every other frame dropped (15 fps),
    timestamps kept: 80 frames in 4 s, which duration x nominal fps counts as 119."""
    subprocess.run(
        [
            *ffmpeg_quiet(),
            "-f",
            "lavfi",
            "-i",
            f"testsrc2=size=320x240:rate=30:duration={seconds}",
            "-vf",
            f"select='lt(n\\,{n_start})+not(mod(n\\,2))'",
            "-fps_mode",
            "vfr",
            "-c:v",
            "libx264",
            "-pix_fmt",
            "yuv420p",
            str(path),
        ],
        check=True,
    )
    return path


def write_hdr_clip(path: Path, transfer: str, signals: tuple[float, ...], n: int = 36) -> Path:
    """A 10-bit HEVC clip tagged HLG ("hlg") or PQ ("pq"), BT.2020, limited range, made
    of grey vertical bands at the given non-linear signal levels (0-1) and a small
    moving block (so frames differ), encoded losslessly."""
    w, h = 128, 64
    trc = {"hlg": "arib-std-b67", "pq": "smpte2084"}[transfer]
    frames = []
    for i in range(n):
        y = np.zeros((h, w), np.uint16)
        band = w // len(signals)
        for k, e in enumerate(signals):
            y[:, k * band : (k + 1) * band] = round(64 + 876 * e)
        x = (i * 3) % (w - 8)
        y[h - 8 :, x : x + 8] = 64 + 876
        uv = np.full((h // 2, w // 2), 512, np.uint16)
        frames.append(np.concatenate([y.ravel(), uv.ravel(), uv.ravel()]).astype("<u2").tobytes())
    subprocess.run(
        [
            *ffmpeg_quiet(),
            "-f",
            "rawvideo",
            "-pix_fmt",
            "yuv420p10le",
            "-s",
            f"{w}x{h}",
            "-r",
            "30",
            "-i",
            "-",
            "-c:v",
            "libx265",
            "-pix_fmt",
            "yuv420p10le",
            "-x265-params",
            f"log-level=error:lossless=1:colorprim=bt2020:transfer={trc}:colormatrix=bt2020nc",
            "-color_primaries",
            "bt2020",
            "-color_trc",
            trc,
            "-colorspace",
            "bt2020nc",
            str(path),
        ],
        input=b"".join(frames),
        check=True,
    )
    return path
