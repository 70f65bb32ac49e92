"""A texture against a synthetic subject's true albedo.

Each covered texel is a point on S_outer (model mm). `model_to_sfm` (poses.json)
and the SfM-to-truth similarity (camera centres, `recon_truth`) place it in the
truth's world frame; the true albedo is the synthesiser's own skin colour at the
nearest point of the true head (the surface the camera saw there).

Albedo and illumination share one unknown scale per channel (exposure, white
balance, light intensity): no image fixes it without a colour chart. Errors are
reported raw and after one least-squares gain per channel over the covered texels;
the acceptance figure is the latter.

Seam visibility: colour steps across the layout's seams (texels 1.5 texels inside
each of the two faces along a seam edge) against the same steps across ordinary
edges.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from headfit.core import atomic
from headfit.core.errors import InputError
from headfit.core.geometry import Similarity
from headfit.core.meshio import read_mesh
from headfit.models.model import MorphableModel, load_model
from headfit.models.uv import surface_points, texel_grid, uv_layout
from headfit.texture.texture import remap_points


def model_to_truth(
    poses_json: Path | str, sfm_dir: Path | str, frames_meta: Path | str, truth: Path | str
) -> Similarity:
    """Similarity from the fit's model space (mm) to the truth's world (mm)."""
    from headfit.core.cameras import load_model as load_sfm
    from headfit.recon.truth import reconstruction_poses, truth_similarity

    rec = atomic.read_json(poses_json).get("model_to_sfm")
    if not rec:
        raise InputError(poses_json, "no model_to_sfm transform")
    M = np.asarray(rec["matrix"], np.float64)
    s = float(rec["scale"])
    m2s = Similarity(s, M[:3, :3] / s, M[:3, 3])
    s2t = truth_similarity(
        reconstruction_poses(load_sfm(sfm_dir)), atomic.read_json(frames_meta), truth
    )
    return Similarity(s2t.s * m2s.s, s2t.R @ m2s.R, s2t.s * (s2t.R @ m2s.t) + s2t.t)


def _subject(truth_folder: Path | str):
    from headfit.recon.truth import read_truth
    from headfit.synth.config import SynthConfig
    from headfit.synth.subject import make_subject

    t = read_truth(truth_folder)
    cfg = dict(t["config"])
    cfg["distance_mm"] = tuple(cfg["distance_mm"])
    cfg = SynthConfig(**cfg)
    return make_subject(cfg, load_model(cfg.model)), t


def true_albedo(truth_folder: Path | str, points_world: np.ndarray) -> np.ndarray:
    """(N, 3) true albedo in [0, 1] at the true-head points nearest to `points_world`."""

    from headfit.core.geometry import vertex_normals
    from headfit.synth.subject import skin_colour

    subject, _ = _subject(truth_folder)
    v = subject.vertices
    f = subject.model.faces
    from headfit.core.render import make_scene

    scene = make_scene(v, f, threads=1)
    ans = scene.closest_points(points_world)
    p = ans["points"].astype(np.float64)
    fid = ans["primitive_ids"].astype(np.int64)
    uv = ans["primitive_uvs"].astype(np.float64)
    bary = np.c_[1 - uv.sum(1), uv]
    vn = vertex_normals(v, f)
    n = np.einsum("nk,nkc->nc", bary, vn[f[fid]])
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
    hw = np.einsum("nk,nk->n", bary, subject.hair_mask[f[fid]])
    sw = None
    if subject.scalp_mask is not None:
        sw = np.einsum("nk,nk->n", bary, subject.scalp_mask[f[fid]])
    col = skin_colour(subject, p.astype(np.float32), n.astype(np.float32), hw, sw)
    return np.clip(col, 0, 1)


def seam_steps(
    uv_corner: np.ndarray, faces: np.ndarray, texture: np.ndarray
) -> tuple[float, float]:
    """Mean absolute colour step (0-255) across seam edges and across other edges."""
    S = texture.shape[0]
    edges: dict[tuple[int, int], list[tuple[int, int]]] = {}
    for fi, tri in enumerate(faces):
        for k in range(3):
            a, b = int(tri[k]), int(tri[(k + 1) % 3])
            edges.setdefault((min(a, b), max(a, b)), []).append((fi, k))
    side_a, side_b, seam = [], [], []
    ts = np.array([0.25, 0.5, 0.75])

    def inside(fi: int, k: int, a: int, b: int) -> np.ndarray:
        tri = faces[fi]
        uv = uv_corner[fi]
        ia = int(np.flatnonzero(tri == a)[0])
        ib = int(np.flatnonzero(tri == b)[0])
        ic = 3 - ia - ib
        e = (1 - ts)[:, None] * uv[ia] + ts[:, None] * uv[ib]
        d = uv[ic] - e
        d /= np.linalg.norm(d, axis=1, keepdims=True) + 1e-12
        return e + d * (1.5 / S)

    for (a, b), users in edges.items():
        if len(users) != 2:
            continue
        (f0, k0), (f1, k1) = users
        p0, p1 = inside(f0, k0, a, b), inside(f1, k1, a, b)
        uv0 = uv_corner[f0][[int(np.flatnonzero(faces[f0] == a)[0])]]
        uv1 = uv_corner[f1][[int(np.flatnonzero(faces[f1] == a)[0])]]
        side_a.append(p0)
        side_b.append(p1)
        seam.append(np.full(len(ts), np.abs(uv0 - uv1).max() > 1e-4))
    pa, pb, sm = np.concatenate(side_a), np.concatenate(side_b), np.concatenate(seam)

    def look(uv: np.ndarray) -> np.ndarray:
        xy = np.c_[uv[:, 0] * S - 0.5, (1 - uv[:, 1]) * S - 0.5]
        return remap_points(texture.astype(np.float32), xy, cv2.INTER_LINEAR)

    step = np.abs(look(pa) - look(pb)).mean(axis=1)
    return float(step[sm].mean()) if sm.any() else 0.0, float(step[~sm].mean())


def _mm_per_texel(uv_corner: np.ndarray, verts: np.ndarray, faces: np.ndarray, S: int) -> float:
    """Median surface length of a texel's side over the faces."""
    e1 = verts[faces[:, 1]] - verts[faces[:, 0]]
    e2 = verts[faces[:, 2]] - verts[faces[:, 0]]
    a3 = 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)
    d1 = (uv_corner[:, 1] - uv_corner[:, 0]) * S
    d2 = (uv_corner[:, 2] - uv_corner[:, 0]) * S
    a2 = 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
    ok = a2 > 1e-9
    return float(np.sqrt(np.median(a3[ok] / a2[ok])))


def _mae_at(est: np.ndarray, truth: np.ndarray, flat: np.ndarray, S: int, sigma: float):
    """MAE (3,) after the same masked Gaussian blur (sigma texels) of both images:
    the error at the scale the video resolves, not the skin's finest grain."""
    from headfit.texture.compare import smooth

    mask = np.zeros(S * S, bool)
    mask[flat] = True
    mask = mask.reshape(S, S)
    out = []
    for img in (est, truth):
        full = np.zeros((S * S, 3))
        full[flat] = img
        out.append(smooth(full.reshape(S, S, 3), mask, sigma).reshape(-1, 3)[flat])
    return np.abs(out[0] - out[1]).mean(0)


ROOM_LEVELS = 60.0  # a colour this far from the truth (8-bit levels) is another surface's


def crown_colour_errors(
    texture_dir: Path,
    verts: np.ndarray,
    faces: np.ndarray,
    sim: Similarity,
    truth: Path | str,
    gain: np.ndarray,
    model: MorphableModel | None = None,
) -> dict[str, Any]:
    """The scalp map's crown against the true albedo: how much of it is shown as
    seen, and the share of the crown whose shown colour is more than ROOM_LEVELS
    from the truth in some channel (after the texture's gain): painted by another
    surface, the room behind the head. Unseen pixels are hatched, not coloured."""
    from headfit.texture import scalpmap

    d = np.load(texture_dir / "scalp_map.npz")
    crown = d["crown"].astype(bool)
    if not crown.any():
        return {"crown_pixels": 0}
    shown = crown & d["seen_squarely"].astype(bool)
    # what a map that paints every texel any frame saw would show there
    painted = crown & d["seen"].astype(bool)
    summary = atomic.read_json(texture_dir / "summary.json")
    model = model or load_model(summary["config"]["model"])
    grid = scalpmap.map_grid(model, crown.shape[0], float(d["max_deg"]))
    pts = scalpmap.points(grid, verts, faces)[painted]
    est = d["image"][painted].astype(np.float64) * 255.0 * gain
    err_all = np.abs(est - true_albedo(truth, sim.apply(pts)) * 255.0).max(axis=1)
    err = err_all[shown[painted]]
    n = float(crown.sum())
    return {
        "crown_pixels": int(crown.sum()),
        "shown_fraction": round(float(shown.sum() / n), 4),
        "room_coloured_fraction": round(float((err > ROOM_LEVELS).sum()) / n, 5),
        "max_channel_error_p99": round(float(np.percentile(err, 99)), 2) if len(err) else None,
        # the same with every texel any frame saw painted (no unseen marking)
        "painted_fraction_unmarked": round(float(painted.sum() / n), 4),
        "room_coloured_fraction_unmarked": round(float((err_all > ROOM_LEVELS).sum()) / n, 5),
        "room_levels": ROOM_LEVELS,
    }


def evaluate(
    texture_dir: Path | str,
    mesh: Path | str,
    poses_json: Path | str,
    truth: Path | str,
    sfm_dir: Path | str | None = None,
    frames_meta: Path | str | None = None,
    to_truth: Similarity | None = None,
    model: MorphableModel | None = None,
    resolution_mm: float = 1.0,
) -> dict[str, Any]:
    """Texture errors against the true albedo (0-255 units, per channel). The fit's
    model space goes to the truth by `to_truth`, else through SfM (`sfm_dir`,
    `frames_meta`)."""
    texture_dir = Path(texture_dir)
    summary = atomic.read_json(texture_dir / "summary.json")
    cfg = summary["config"]
    if model is None:
        model = load_model(cfg["model"])
    uv_corner = uv_layout(model, None if cfg["model"] == "open" else cfg["model"])
    grid = texel_grid(uv_corner, int(cfg["size"]))
    verts, faces = read_mesh(mesh)
    pts, _ = surface_points(grid, verts, faces)
    idx = grid.index
    cov = cv2.imread(str(texture_dir / "coverage.png"), cv2.IMREAD_GRAYSCALE)
    out: dict[str, Any] = {"coverage_by_region": summary["coverage_by_region"]}
    if to_truth is not None:
        sim = to_truth
    elif sfm_dir is None or frames_meta is None:
        raise InputError(truth, "need the SfM folder and frames.json to reach the truth frame")
    else:
        sim = model_to_truth(poses_json, sfm_dir, frames_meta, truth)
    covered = cov.ravel()[idx] > 0
    truth_rgb = true_albedo(truth, sim.apply(pts[covered])) * 255.0
    tex_faces = grid.face.ravel()[idx][covered]
    S = int(cfg["size"])
    sigma_px = resolution_mm / _mm_per_texel(uv_corner, verts, faces, S)
    for name in ("texture", "texture_raw"):
        img = cv2.imread(str(texture_dir / f"{name}.png"), cv2.IMREAD_COLOR)
        if img is None:
            raise InputError(texture_dir / f"{name}.png", "missing or unreadable")
        est = img.reshape(-1, 3)[idx][covered][:, ::-1].astype(np.float64)
        gain = (est * truth_rgb).sum(0) / np.maximum((est * est).sum(0), 1e-9)
        err = np.abs(est * gain - truth_rgb)
        rec = {
            "gain": np.round(gain, 4).tolist(),
            "mae_raw": np.round(np.abs(est - truth_rgb).mean(0), 3).tolist(),
            "mae": np.round(err.mean(0), 3).tolist(),
            "mae_at_resolution": np.round(
                _mae_at(est * gain, truth_rgb, idx[covered], S, sigma_px), 3
            ).tolist(),
            "mae_by_region": {},
        }
        for region, mask in model.regions.items():
            sel = mask[faces[tex_faces]].all(axis=1)
            if sel.any():
                rec["mae_by_region"][region] = np.round(err[sel].mean(0), 3).tolist()
        out[name] = rec
    if (texture_dir / "scalp_map.npz").is_file():
        gain = np.asarray(out["texture"]["gain"])
        out["scalp_map_crown"] = crown_colour_errors(texture_dir, verts, faces, sim, truth, gain)
    tex = cv2.imread(str(texture_dir / "texture.png"), cv2.IMREAD_COLOR)
    seam, interior = seam_steps(uv_corner, faces, tex.astype(np.float32))
    out["seam_step"] = round(seam, 3)
    out["edge_step"] = round(interior, 3)
    out["units"] = "8-bit levels (0-255) per channel, RGB"
    return out
