"""Exposure gains per frame and channel, and the room's light fitted to the blended
colours (an ambient share, a key light fixed to the head and a fill from the
camera side), which the texture divides out."""

from __future__ import annotations

from typing import Any

import numpy as np


def solve_gains(
    idx: np.ndarray, frame: np.ndarray, rgb: np.ndarray, w: np.ndarray, n_points: int, n_frames: int
) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame, per-channel gains (n_frames, 3) and the gain-corrected weighted
    mean colour of each point (n_points, 3), by alternation: the points' mean over
    frames, then each frame's weighted mean log ratio to it (ratios beyond 25%
    left out: occlusion errors, specular spots), normalised to a median gain of 1."""
    log_g = np.zeros((n_frames, 3))
    lrgb = np.log(np.maximum(rgb, 1e-3))
    for _ in range(6):
        T = blend(idx, rgb / np.exp(log_g[frame]), w, n_points)
        ok = T[idx].min(axis=1) > 0.02
        r = lrgb - np.log(np.maximum(T[idx], 1e-3))
        new = np.zeros((n_frames, 3))
        for c in range(3):
            good = ok & (np.abs(r[:, c] - log_g[frame, c]) < 0.25)
            ww = w * good
            sw = np.bincount(frame, weights=ww, minlength=n_frames)
            sr = np.bincount(frame, weights=ww * r[:, c], minlength=n_frames)
            cnt = np.bincount(frame[good], minlength=n_frames)
            # too few shared texels: keep gain 1
            new[:, c] = np.where(cnt >= 50, sr / np.maximum(sw, 1e-12), 0.0)
        log_g = new - np.median(new, axis=0)
    gains = np.exp(log_g)
    return gains, blend(idx, rgb / gains[frame], w, n_points)


def blend(idx: np.ndarray, rgb: np.ndarray, w: np.ndarray, n: int) -> np.ndarray:
    W = np.bincount(idx, weights=w, minlength=n)
    out = np.zeros((n, 3))
    for c in range(3):
        out[:, c] = np.bincount(idx, weights=w * rgb[:, c], minlength=n)
    return out / np.maximum(W, 1e-12)[:, None]


def light_direction(az: float, el: float) -> np.ndarray:
    return np.array([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)])


def shading(
    normals: np.ndarray, light: dict[str, Any], view_cos: np.ndarray | float = 1.0
) -> np.ndarray:
    """(N,) relative irradiance, 1 for a surface facing the key light and seen
    head-on: an ambient share b plus a key light l, both fixed in model space (the
    head stays still in the room), plus a fill share f that comes from the camera
    side and so goes with the cosine of the viewing angle (`view_cos`: the texel's
    weighted mean over the frames blended; the blend is linear, so this is exact).
    Floored: a surface in deep shadow would turn noise into albedo."""
    b = light["ambient_share"]
    f = light.get("fill_share", 0.0)
    key = np.clip(normals @ np.asarray(light["direction"]), 0, None)
    return np.maximum((b + key + f * view_cos) / (1 + b + f), 0.05)


def fit_light(
    colour: np.ndarray, normals: np.ndarray, view_cos: np.ndarray | None = None
) -> dict[str, Any]:
    """Robust fit of colour = albedo * shading(n, view_cos) over points (blended
    colour (N, 3) in [0, 1], model-space unit normals, mean viewing cosines) with
    one albedo for all: the head's albedo is assumed not to vary with the normal,
    so what does is light. Without `view_cos` there is no fill term."""
    from scipy.optimize import least_squares

    if len(colour) > 6000:  # plenty for 7 parameters; keeps the fit to a second
        pick = np.linspace(0, len(colour) - 1, 6000).astype(int)
        colour, normals = colour[pick], normals[pick]
        view_cos = None if view_cos is None else view_cos[pick]
    with_fill = view_cos is not None

    def light_of(x: np.ndarray) -> dict[str, Any]:
        light = {"ambient_share": float(np.exp(x[3])), "direction": light_direction(x[4], x[5])}
        if with_fill:
            light["fill_share"] = float(np.exp(x[6]))
        return light

    def resid(x: np.ndarray) -> np.ndarray:
        s = shading(normals, light_of(x), 1.0 if view_cos is None else view_cos)
        return (colour - x[:3][None, :] * s[:, None]).ravel()

    base = np.median(colour, axis=0)
    best = None
    # a handful of starts: the clamped cosine has local minima
    for az in np.radians([-120, 0, 120]):
        for el in np.radians([0, 50]):
            x0 = np.r_[base * 1.3, np.log(1.0), az, el]
            if with_fill:
                x0 = np.r_[x0, np.log(0.3)]
            r = least_squares(resid, x0, loss="soft_l1", f_scale=0.03, max_nfev=200)
            if best is None or r.cost < best.cost:
                best = r
    light = light_of(best.x)
    light["direction"] = np.round(light["direction"], 5).tolist()
    light["albedo_mean"] = [round(float(v), 5) for v in best.x[:3]]
    light["cost"] = float(best.cost)
    return light
