"""Synthesiser: render and encode 250 frames at 1080p (target: 180 s on this machine),
then dlib on its frames with |yaw| <= 30 (targets: found in 90%, RMS <= 5% IOD)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from common import BIN, parser, run_timed, write  # noqa: E402

from headfit.models.check import synth_video_agreement  # noqa: E402

TARGET_S = 180.0


def main() -> None:
    args = parser(__doc__).parse_args()
    out = args.cache / "synth_seed1"
    cmd = [
        str(BIN / "headfit"),
        "synth",
        "--seed",
        "1",
        "--out",
        str(out),
        "--frames",
        "250",
        "--width",
        "1920",
        "--height",
        "1080",
    ]
    figures = run_timed(cmd)
    truth = json.loads((out / "truth" / "truth.json").read_text())
    dlib = synth_video_agreement(out, downscale=2.0)
    record = {
        **figures,
        "n_frames": len(truth["frames"]),
        "size": "1920x1080",
        "target_seconds": TARGET_S,
        "dlib_found_fraction_yaw30": round(dlib["found_fraction"], 4),
        "dlib_rms_iod_no_jawline": round(dlib["rms_iod_no_jawline"], 4),
        "dlib_rms_iod_jawline": round(dlib["rms_iod_jawline"], 4),
    }
    record["meets_target"] = (
        figures["seconds"] <= TARGET_S
        and dlib["found_fraction"] >= 0.9
        and dlib["rms_iod_no_jawline"] <= 0.05
    )
    write(args.out, "synth", record)


if __name__ == "__main__":
    main()
