"""All-pose sampling: the frames stage 2 fits, by their direction around the head
(one per 15 degrees of azimuth for a video; every registered photo of a photo set,
spread over the view directions). Angles in degrees in the head's frame."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from headfit.core import atomic
from headfit.core.cameras import Camera, load_cameras
from headfit.core.errors import HeadfitError
from headfit.core.geometry import Similarity
from headfit.core.log import get_logger
from headfit.fit.config import SCHEMA_VERSION, FitConfig
from headfit.fit.records import (
    sim_from_record,
)

log = get_logger()


def camera_angles(T: Similarity, views: dict[str, Camera]) -> dict[str, tuple[float, float]]:
    """Azimuth and elevation (degrees) of every camera around the head, in model space:
    azimuth 0 in front of the face (+z), 90 at the head's left (+x), elevation up (+y)."""
    Ti = T.inverse()
    out = {}
    for name, v in views.items():
        c = Ti.apply(v.centre[None])[0]
        az = math.degrees(math.atan2(c[0], c[2]))
        el = math.degrees(math.atan2(c[1], math.hypot(c[0], c[2])))
        out[name] = (az, el)
    return out


def sample_frames(
    angles: dict[str, tuple[float, float]], step_deg: float, max_elevation_deg: float
) -> list[dict[str, Any]]:
    """Per azimuth target (0, step, 2 step, ...), the registered frame nearest in azimuth
    with |elevation| <= max, if one lies within half a step."""
    out = []
    names = sorted(angles)
    az = np.array([angles[n][0] for n in names])
    el = np.array([angles[n][1] for n in names])
    ok = np.abs(el) <= max_elevation_deg
    n_targets = max(1, int(round(360.0 / step_deg)))
    used: set[str] = set()
    for i in range(n_targets):
        target = i * step_deg
        d = np.abs((az - target + 180.0) % 360.0 - 180.0)
        d[~ok] = np.inf
        j = int(np.argmin(d))
        if d[j] <= step_deg / 2 and names[j] not in used:
            used.add(names[j])
            out.append(
                {
                    "target_deg": target,
                    "file": names[j],
                    "azimuth_deg": round(float(az[j]), 3),
                    "elevation_deg": round(float(el[j]), 3),
                }
            )
    return out


def spread_frames(angles: dict[str, tuple[float, float]], n_max: int) -> list[dict[str, Any]]:
    """Every frame of `angles` (azimuth, elevation in degrees), or `n_max` of them spread
    over the view directions: farthest-point sampling on the unit sphere, from the frame
    nearest the front of the face (a photo set of hundreds need not cost hundreds)."""
    names = sorted(angles)
    az = np.radians([angles[n][0] for n in names])
    el = np.radians([angles[n][1] for n in names])
    dirs = np.stack([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)], axis=1)
    chosen = list(range(len(names)))
    if len(names) > n_max:
        chosen = [int(np.argmax(dirs[:, 2]))]
        gap = 1.0 - dirs @ dirs[chosen[0]]  # 1 - cos: angular distance to the nearest chosen
        while len(chosen) < n_max:
            j = int(np.argmax(gap))
            chosen.append(j)
            gap = np.minimum(gap, 1.0 - dirs @ dirs[j])
    return [
        {
            "file": names[j],
            "azimuth_deg": round(float(np.degrees(az[j])), 3),
            "elevation_deg": round(float(np.degrees(el[j])), 3),
        }
        for j in sorted(chosen)
    ]


def sample_mode(cfg: FitConfig, source_type: str | None) -> str:
    """`bins` or `all`: what `allpose_sample: auto` means for this source."""
    if cfg.allpose_sample != "auto":
        return cfg.allpose_sample
    return "all" if source_type == "images" else "bins"


def allpose(
    stage1_json: Path | str,
    sfm_dir: Path | str,
    out_path: Path | str,
    cfg: FitConfig | None = None,
    frames_meta: Path | str | None = None,
) -> dict[str, Any]:
    """`fit/allpose.json`: the frames stage 2 fits (`fit.allpose_sample`; the source type
    comes from `frames_meta`, the frames stage's `frames.json`), and every registered
    frame's angles."""
    cfg = cfg or FitConfig()
    s1 = atomic.read_json(stage1_json)
    views = load_cameras(sfm_dir)
    angles = camera_angles(sim_from_record(s1["T"]), views)
    source_type = atomic.read_json(frames_meta).get("source_type") if frames_meta else None
    mode = sample_mode(cfg, source_type)
    if mode == "all":
        sampled = spread_frames(angles, cfg.max_sampled_frames)
    else:
        sampled = sample_frames(angles, cfg.azimuth_step_deg, cfg.max_elevation_deg)
    if not sampled:
        raise HeadfitError(
            f"{sfm_dir}: no registered frame within {cfg.max_elevation_deg} degrees of elevation"
        )
    record = {
        "schema_version": SCHEMA_VERSION,
        "sample": mode,
        "source_type": source_type,
        "step_deg": cfg.azimuth_step_deg,
        "max_elevation_deg": cfg.max_elevation_deg,
        "max_sampled_frames": cfg.max_sampled_frames,
        "sampled": sampled,
        "angles": {
            n: {"azimuth_deg": round(a, 3), "elevation_deg": round(e, 3)}
            for n, (a, e) in angles.items()
        },
    }
    atomic.write_json(out_path, record)
    log.info("all-pose (%s): %d frames sampled of %d registered", mode, len(sampled), len(views))
    return record
