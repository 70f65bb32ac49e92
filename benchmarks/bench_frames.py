"""Frames stage: sample 250 frames from a 60 s 1080p30 H.264 video (target: 20 s)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from common import BIN, parser, run_timed, write  # noqa: E402

TARGET_S = 20.0
W, H, FPS, SECONDS = 1920, 1080, 30, 60


def make_video(path: Path) -> Path:
    """A textured, moving 1080p30 scene encoded with libx264 (as phones do)."""
    if path.exists():
        return path
    import imageio_ffmpeg

    path.parent.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    # Multi-scale texture larger than the frame; the camera pans across it.
    base = rng.integers(0, 255, (H // 8 + 80, W // 8 + 160, 3), np.uint8)
    tex = cv2.resize(base, None, fx=8, fy=8, interpolation=cv2.INTER_CUBIC)
    tex = cv2.addWeighted(tex, 0.7, rng.integers(0, 255, tex.shape, np.uint8), 0.3, 0)
    tmp = path.with_suffix(".tmp.mp4")
    cmd = [
        imageio_ffmpeg.get_ffmpeg_exe(),
        "-y",
        "-loglevel",
        "error",
        "-f",
        "rawvideo",
        "-pix_fmt",
        "bgr24",
        "-s",
        f"{W}x{H}",
        "-r",
        str(FPS),
        "-i",
        "-",
        "-c:v",
        "libx264",
        "-preset",
        "veryfast",
        "-crf",
        "23",
        "-pix_fmt",
        "yuv420p",
        str(tmp),
    ]
    enc = subprocess.Popen(cmd, stdin=subprocess.PIPE)
    for i in range(FPS * SECONDS):
        x = int(320 + 300 * np.sin(i / 90.0))
        y = int(320 + 300 * np.cos(i / 130.0))
        enc.stdin.write(
            np.ascontiguousarray(tex[y // 2 : y // 2 + H, x // 2 : x // 2 + W]).tobytes()
        )
    enc.stdin.close()
    if enc.wait() != 0:
        raise SystemExit("ffmpeg failed to encode the benchmark video")
    tmp.rename(path)
    return path


def main() -> None:
    args = parser(__doc__).parse_args()
    video = make_video(args.cache / "frames_60s_1080p30.mp4")
    out = args.cache / "frames_out"
    figures = run_timed(
        [
            str(BIN / "headfit"),
            "frames",
            "--input",
            str(video),
            "--out-dir",
            str(out),
            "--n-frames",
            "250",
            "--threads",
            "2",
        ]
    )
    n = len(list((out / "frames").glob("*.jpg")))
    write(
        args.out,
        "frames",
        {
            **figures,
            "n_frames": n,
            "video": f"{W}x{H} {FPS} fps {SECONDS} s h264",
            "target_seconds": TARGET_S,
            "meets_target": figures["seconds"] <= TARGET_S and n == 250,
        },
    )


if __name__ == "__main__":
    main()
