"""dlib on a synthetic video: fraction of frames with |yaw| <= 30 degrees where the
face is found, and RMS of its 68 points (jawline excluded) against the true
landmark projections, as a fraction of the inter-ocular distance."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np

from headfit.dlib_face import detect_faces
from headfit.model import JAWLINE, NON_JAWLINE


def evaluate(folder: Path, max_yaw: float = 30.0) -> dict[str, float]:
    truth = json.loads((folder / "truth" / "truth.json").read_text())
    yaws = np.array([f["yaw_deg"] for f in truth["frames"]])
    cap = cv2.VideoCapture(str(folder / "video.mp4"))
    found = total = 0
    errs, jaw = [], []
    i = -1
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        i += 1
        if abs(yaws[i]) > max_yaw:
            continue
        total += 1
        faces = detect_faces(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB), downscale=2.0)
        if not faces:
            continue
        found += 1
        gt = np.array(truth["landmarks"][i]["points"])
        face = min(faces, key=lambda f: np.linalg.norm(f.points.mean(0) - gt.mean(0)))
        iod = np.linalg.norm(gt[36] - gt[45])
        e = np.linalg.norm(face.points - gt, axis=1) / iod
        errs.append(np.sqrt(np.mean(e[NON_JAWLINE] ** 2)))
        jaw.append(np.sqrt(np.mean(e[JAWLINE] ** 2)))
    return {
        "frames_within_yaw": total,
        "found_fraction": found / max(total, 1),
        "rms_iod_no_jawline": float(np.sqrt(np.mean(np.square(errs)))) if errs else None,
        "rms_iod_jawline": float(np.sqrt(np.mean(np.square(jaw)))) if jaw else None,
    }


if __name__ == "__main__":
    print(json.dumps(evaluate(Path(sys.argv[1])), indent=2))
