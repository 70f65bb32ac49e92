"""Landmarks stage on a 250-frame 1080p synthetic video (target: 30 s), with the
fraction of frames within 30 degrees of yaw where the face is found (target 90%),
back views marked frontal (target 0) and RMS against the true landmarks (5% IOD)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from common import BIN, frames_cmd, parser, run_timed, write  # noqa: E402

from headfit.models.model import JAWLINE, NON_JAWLINE  # noqa: E402

TARGET_S = 30.0


def main() -> None:
    args = parser(__doc__).parse_args()
    video = args.cache / "synth_seed1"
    if not (video / "video.mp4").exists():
        run_timed([str(BIN / "headfit"), "synth", "--seed", "1", "--out", str(video)])
    work = args.cache / "landmarks_seed1"
    run_timed(frames_cmd(video / "video.mp4", work, 250))
    cache = work / "landmarks_cache.jsonl"
    cache.unlink(missing_ok=True)  # time a cold run
    figures = run_timed(
        [
            str(BIN / "headfit"),
            "landmarks",
            "--frames",
            str(work / "frames"),
            "--out",
            str(work / "landmarks.json"),
        ]
    )
    truth = json.loads((video / "truth" / "truth.json").read_text())
    lm = json.loads((work / "landmarks.json").read_text())
    meta = json.loads((work / "frames.json").read_text())
    yaw = np.array([f["yaw_deg"] for f in truth["frames"]])
    src = [f["source_index"] for f in meta["frames"]]
    near = [r for r in lm["frames"] if abs(yaw[src[r["index"]]]) <= 30]
    found = sum(r["face"] is not None for r in near) / max(len(near), 1)
    back = sum(r["frontal"] for r in lm["frames"] if abs(yaw[src[r["index"]]]) > 120)
    e, j = [], []
    for r in lm["frames"]:
        if r["face"] is None:
            continue
        gt = np.array(truth["landmarks"][src[r["index"]]]["points"])
        d = np.linalg.norm(np.array(r["face"]["points"]) - gt, axis=1) / np.linalg.norm(
            gt[36] - gt[45]
        )
        e.append(np.sqrt(np.mean(d[NON_JAWLINE] ** 2)))
        j.append(np.sqrt(np.mean(d[JAWLINE] ** 2)))
    rms = float(np.sqrt(np.mean(np.square(e))))
    write(
        args.out,
        "landmarks",
        {
            **figures,
            "n_frames": len(lm["frames"]),
            "found_fraction_yaw30": round(found, 4),
            "back_views_frontal": int(back),
            "n_frontal": len(lm["frontal"]),
            "rms_iod_no_jawline": round(rms, 4),
            "rms_iod_jawline": round(float(np.sqrt(np.mean(np.square(j)))), 4),
            "target_seconds": TARGET_S,
            "meets_target": figures["seconds"] <= TARGET_S
            and found >= 0.9
            and back == 0
            and rms <= 0.05,
        },
    )


if __name__ == "__main__":
    main()
