"""Open model: size, variance, mean measures, and landmark agreement with dlib on
renders of 20 random 2-sd shapes at each yaw in -20..20 degrees (100 renders)."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from common import parser, write  # noqa: E402

from headfit.commands import model_summary  # noqa: E402
from headfit.models.check import landmark_agreement  # noqa: E402
from headfit.models.model import load_model  # noqa: E402


def main() -> None:
    args = parser(__doc__).parse_args()
    t0 = time.perf_counter()
    info = model_summary("open")
    model = load_model("open")
    rows = []
    for i in range(20):
        v = model.shape(model.sample_alpha(1000 + i, sd=2.0))
        for yaw in (-20, -10, 0, 10, 20):
            rows.append(landmark_agreement(model, v, yaw))
    found = [r for r in rows if r["found"]]
    rms = float(np.sqrt(np.mean([r["rms_no_jaw"] ** 2 for r in found])))
    jaw = float(np.sqrt(np.mean([r["rms_jaw"] ** 2 for r in found])))
    write(
        args.out,
        "model",
        {
            **info,
            "landmark_renders": len(rows),
            "landmark_found_fraction": len(found) / len(rows),
            "landmark_rms_iod_no_jawline": round(rms, 4),
            "landmark_rms_iod_jawline": round(jaw, 4),
            "seconds": round(time.perf_counter() - t0, 2),
            "meets_target": rms <= 0.05 and info["n_components"] >= 30,
        },
    )


if __name__ == "__main__":
    main()
