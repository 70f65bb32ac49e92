"""A sitter who cannot keep still: the head and torso drift together relative to the
room, with smooth postural sway and breathing (world mm).

Each frame's pose maps the sitter's rest frame (the subject's model space) into the
room, `x_room = R @ x_rest + t`, turning about the head's centre. The sway is scaled
so that its largest distance from the mean position of the head's centre over the
capture is `sway_mm`, and its largest turn from the mean orientation `sway_deg`.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from headfit.core.cameras import Camera
from headfit.synth.camera_path import smooth_noise
from headfit.synth.config import SynthConfig

BREATH_HZ = 0.25  # about 15 breaths a minute
BREATH_SHARE = 0.15  # of the sway's amplitude: the chest lifts the head a little


def sitter_poses(
    cfg: SynthConfig, centre: np.ndarray
) -> list[tuple[np.ndarray, np.ndarray]] | None:
    """(R, t) per frame, rest frame -> room (mm), or None for a sitter who keeps still."""
    if cfg.sway_mm <= 0 and cfg.sway_deg <= 0:
        return None
    n = cfg.n_frames
    rng = np.random.default_rng([cfg.seed, cfg.session, 65537])
    # postural sway: a few slow excursions over the capture, plus breathing
    shift = np.stack([smooth_noise(rng, n, 6) for _ in range(3)], axis=1)
    time_s = np.arange(n) / cfg.fps
    breath = np.sin(2 * np.pi * BREATH_HZ * time_s + rng.uniform(0, 2 * np.pi))
    shift = _scaled(shift, (1 - BREATH_SHARE) * cfg.sway_mm)
    shift[:, 1] += BREATH_SHARE * cfg.sway_mm * breath
    shift = _scaled(shift, cfg.sway_mm)
    turn = np.stack([smooth_noise(rng, n, 5) for _ in range(3)], axis=1)
    turn = _scaled(turn, np.radians(cfg.sway_deg))
    poses = []
    for i in range(n):
        R = Rotation.from_rotvec(turn[i]).as_matrix()
        poses.append((R, centre + shift[i] - R @ centre))
    return poses


def _scaled(x: np.ndarray, peak: float) -> np.ndarray:
    """`x` (N, 3) about its mean, scaled so that its largest norm is `peak`."""
    x = x - x.mean(axis=0)
    biggest = float(np.linalg.norm(x, axis=1).max())
    return x * (peak / biggest) if biggest > 0 else x


def in_head_frame(cam: Camera, pose: tuple[np.ndarray, np.ndarray]) -> Camera:
    """A room camera as seen from the sitter's rest frame: cam_from_rest =
    cam_from_room @ room_from_rest."""
    R, t = pose
    return Camera(cam.name, cam.intrinsics, cam.R @ R, cam.R @ t + cam.t)


def motion_figures(
    poses: list[tuple[np.ndarray, np.ndarray]] | None, centre: np.ndarray
) -> dict[str, float]:
    """The sway as it happened: the largest and the 95th-percentile distance (mm) of
    the head's centre from its mean position, and turn (degrees) from the mean
    orientation."""
    if poses is None:
        return {"max_mm": 0.0, "p95_mm": 0.0, "max_deg": 0.0, "p95_deg": 0.0}
    c = np.array([R @ centre + t for R, t in poses])
    d = np.linalg.norm(c - c.mean(axis=0), axis=1)
    rots = Rotation.from_matrix(np.array([R for R, _ in poses]))
    ang = np.degrees((rots * rots.mean().inv()).magnitude())
    return {
        "max_mm": float(d.max()),
        "p95_mm": float(np.percentile(d, 95)),
        "max_deg": float(ang.max()),
        "p95_deg": float(np.percentile(ang, 95)),
    }
