"""The camera path: a handheld-looking orbit around the head and, on request, a pass
over its top (world mm; cameras in COLMAP's convention)."""

from __future__ import annotations

import numpy as np

from headfit.core.cameras import Camera
from headfit.core.render import look_at
from headfit.synth.config import SynthConfig


def smooth_noise(rng: np.random.Generator, n: int, knots: int) -> np.ndarray:
    """Smooth zero-mean unit-ish noise over n samples (cubic through random knots)."""
    from scipy.interpolate import CubicSpline

    x = np.linspace(0, 1, knots)
    return CubicSpline(x, rng.standard_normal(knots))(np.linspace(0, 1, n))


def trajectory(cfg: SynthConfig, centre: np.ndarray, K: np.ndarray) -> list[Camera]:
    """A handheld-looking orbit around `centre` (world mm), then (`top_pass`) a pass
    over the top of the head."""
    n_top = int(round(cfg.top_pass * cfg.n_frames))
    cams = _orbit(cfg, centre, K, cfg.n_frames - n_top)
    if n_top:
        cams += _top_pass(cfg, centre, K, n_top, cams[-1])
    return cams


def _top_pass(cfg: SynthConfig, centre: np.ndarray, K: np.ndarray, n: int, last: Camera):
    """The camera rises from where the orbit ended to `top_elevation_deg` over the
    first 40% of the pass, circling on, and goes once round the head in all, looking
    down at the top of the head; hand-held jitter as in the orbit."""
    rng = np.random.default_rng([cfg.seed, cfg.session, 7919])
    eye0 = -last.R.T @ last.t - centre
    az0 = np.arctan2(eye0[0], eye0[2])
    el0 = np.arcsin(eye0[1] / np.linalg.norm(eye0))
    t = np.linspace(0, 1, n + 1)[1:]
    rise = np.clip(t / 0.4, 0, 1)
    rise = rise * rise * (3 - 2 * rise)  # smoothstep
    el = el0 + (np.radians(cfg.top_elevation_deg) - el0) * rise
    az = az0 + 2 * np.pi * t + 0.02 * smooth_noise(rng, n, 7)
    dist = np.linalg.norm(eye0) + 20.0 * smooth_noise(rng, n, 5)
    # aim between the centre and the crown, wandering by about 8 mm
    aim = (
        centre
        + np.array([0.0, 60.0, 0.0])
        + 8.0 * np.c_[smooth_noise(rng, n, 9), np.zeros(n), smooth_noise(rng, n, 9)]
    )
    cams = []
    for i in range(n):
        eye = centre + dist[i] * np.array(
            [np.sin(az[i]) * np.cos(el[i]), np.sin(el[i]), np.cos(az[i]) * np.cos(el[i])]
        )
        R, _ = look_at(eye, aim[i])
        cams.append(Camera.pinhole(K, cfg.width, cfg.height, R, -R @ eye))
    return cams


def _orbit(cfg: SynthConfig, centre: np.ndarray, K: np.ndarray, n: int) -> list[Camera]:
    rng = np.random.default_rng([cfg.seed, cfg.session, 104729])
    t = np.linspace(0, 1, n)
    start = rng.uniform(-20, 20)
    # a partial orbit is centred on the face; a full one starts near it
    centre_t = 0.5 if cfg.azimuth_span_deg < 360 else 0.0
    az = np.radians(start + cfg.azimuth_span_deg * (t - centre_t + 0.015 * smooth_noise(rng, n, 9)))
    el = np.radians(
        cfg.elevation_mean_deg
        + cfg.elevation_amp_deg
        * np.clip(
            0.8 * np.sin(2 * np.pi * (1.5 * t + rng.uniform())) + 0.2 * smooth_noise(rng, n, 7),
            -1,
            1,
        )
    )
    lo, hi = cfg.distance_mm
    dist = (lo + hi) / 2 + (hi - lo) / 2 * np.clip(
        0.7 * np.sin(2 * np.pi * (t + rng.uniform())) + 0.3 * smooth_noise(rng, n, 6), -1, 1
    )
    roll = np.radians(3.0 * smooth_noise(rng, n, 11))
    aim = (
        centre
        + np.c_[smooth_noise(rng, n, 13), smooth_noise(rng, n, 13), smooth_noise(rng, n, 13)] * 12.0
    )
    cams = []
    for i in range(n):
        eye = centre + dist[i] * np.array(
            [np.sin(az[i]) * np.cos(el[i]), np.sin(el[i]), np.cos(az[i]) * np.cos(el[i])]
        )
        R, _ = look_at(eye, aim[i])
        c, s = np.cos(roll[i]), np.sin(roll[i])
        R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ R
        cams.append(Camera.pinhole(K, cfg.width, cfg.height, R, -R @ eye))
    return cams
