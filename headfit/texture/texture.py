"""`headfit texture`: the video's colour on S_outer's fixed topology.

S_outer (`--mesh`) is the head's outer surface, as the camera saw it: the hair
layer over the skin head S_final, and S_final itself where there is no hair (the
same topology, so texture and visit comparison work on any head). With
`--skin-mesh` (S_final), a layer thinner than `skin_below_mm` is taken for G's
noise and textured on S_final (`textured_surface`); "S_outer" below is that
textured surface.
Every registered frame of `poses.json` is projected onto S_outer (model space, mm)
with its pose and its COLMAP camera (lens distortion included). Each texel is a
point of S_outer's topology; it takes its colour where the dense mesh G (`--g-mesh`)
crosses the texel's normal within `onto_g_mm`, else on S_outer itself: the fit is
smooth and a few mm off the real surface, so views of a point on S_outer see
slightly different skin (parallax) and blur it, while on G they agree. A texel
takes a frame's colour where the frame sees it: facing the camera by more than
`min_cos` and not hidden, judged against a depth map of S_outer cast through the
frame at `depth_scale` resolution. Each observation is weighted by cos^4 of the
viewing angle, (d_ref / d)^2 for distance, the frame's sharpness (variance of the
Laplacian relative to the video's median) and a weight that falls within
`edge_margin` of S_outer's outline in the frame (where a fitted surface a little
larger than the head takes the background), and divided by the frame's exposure gain.

Exposure gains (one per frame and channel) are solved first on a subsample of the
texels, on half-size frames: alternately the texels' weighted mean over frames and
each frame's median ratio to it, normalised to a median gain of 1. This removes
auto-exposure and white-balance drift.

De-lighting (`delight: lambert`): the head stays still under the room's light, so
its shading is a fixed function of the surface normal in model space, plus a fill
light that comes from the camera side (indoors, the room behind the phone), so it
goes with the cosine of the viewing angle. We fit
albedo_c * (b + max(0, n . l) + f cos) / (1 + b + f) robustly to the blended
subsample (one light direction l, an ambient share b, a fill share f, a colour
per channel; cos is the texel's weighted mean viewing cosine, exact for a linear
blend) and divide it out. On the benchmark the fill term took the error of the
lightest skin from 13 to 8.5 levels.
The fit assumes albedo does not vary with the normal at low frequency; a head whose
hair covers only the top breaks that, which is why it can be switched off
(`delight: none`) and why `texture_raw.png` (before de-lighting) is written too.
The absolute scale of albedo x illumination is not observable without a colour
chart: albedo is reported relative to a surface lit head-on by the fitted light.

Work is split over `threads` worker processes by a fixed stride of frames and the
sums are added in stride order, so the result does not depend on scheduling. The
default is one: on 2 cores two workers took 20.7 s against 17.3 s for one on the
benchmark video (starting them and sending them the job costs more than they
gain), and a one-thread texture lets the workflow evaluate the video beside it.
`frame_step` 2 (the default) uses every other registered frame, and at most
`max_frames` (90) frames are used (a larger step where there are more), so a
video's cost is bounded: on the benchmark (250 frames at 1080p, step 3) the albedo
error differs from step 2's by 0.02-0.16 level.

Outputs (`texture/`): texture.png (albedo, padded across seams), texture_raw.png,
coverage.png (texels seen), head.obj + head.mtl (the textured surface with its UVs,
model mm), surface.ply (the same surface, for the visit comparison),
head_colours.ply (per-vertex albedo), scalp_map.png / scalp_coverage.png /
scalp_map.npz (see `scalpmap`; with each pixel's mean viewing cosine, the zones
and the hair map), scalp_hair.png (hair, skin or undecided: `hairmap`),
summary.json (coverage per region, hair coverage per zone `scalp_zones`, gains,
light, timings).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from headfit.core import atomic
from headfit.core.cameras import Camera
from headfit.core.errors import InputError
from headfit.core.images import to_u8, write_png
from headfit.core.log import get_logger
from headfit.core.meshio import read_mesh, write_ply
from headfit.evaluate.crown import MIN_VIEWS, SEEN_WITHIN_DEG
from headfit.models.model import MorphableModel, load_model
from headfit.models.uv import TexelGrid, pad_index, surface_points, texel_grid, uv_layout
from headfit.texture.config import TextureConfig
from headfit.texture.shading import blend, fit_light, shading, solve_gains
from headfit.texture.views import (
    Projector,
    Surface,
    g_in_model,
    load_poses,
    observe,
    onto_g,
    remap_points,
    sample,
    sharpness,
)

log = get_logger()
SCHEMA_VERSION = 1


def _read(path: Path, reduced: bool) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_REDUCED_COLOR_2 if reduced else cv2.IMREAD_COLOR)
    if img is None:
        raise InputError(path, "frame missing or unreadable")
    return img


@dataclass
class _BlendJob:
    cfg: TextureConfig
    frames_dir: Path
    fps: list[Camera]
    surf: Surface
    depths: list[np.ndarray]
    outlines: list[np.ndarray]
    gains: np.ndarray | None = None
    sharp_w: np.ndarray | None = None
    d_ref: float = 1.0


_BLEND_JOB: _BlendJob | None = None  # set for the forked workers of one run()


def _init_worker(job: _BlendJob) -> None:
    global _BLEND_JOB
    _BLEND_JOB = job
    cv2.setNumThreads(1)


def _map(fn, strides: list[list[int]]) -> list:
    """fn over the frame strides, in worker processes when there are several
    (numpy holds the GIL too often here for threads to help); results in stride
    order. Workers are started by a fork server, not forked from this process:
    a child forked after OpenCV or Open3D started their thread pools here can
    wait forever on a lock it inherited."""
    if len(strides) == 1:
        return [fn(strides[0])]
    import multiprocessing as mp

    pool = mp.get_context("forkserver").Pool(
        len(strides), initializer=_init_worker, initargs=(_BLEND_JOB,)
    )
    try:
        out = pool.map(fn, strides)
    except BaseException:
        pool.terminate()
        raise
    pool.close()  # let the workers exit: terminate() SIGTERMs them mid-teardown
    pool.join()
    return out


def edge_weight(
    D: np.ndarray, px: np.ndarray, width: int, margin: float, floor: float = 0.05
) -> np.ndarray:
    """(M,) weight in [floor, 1] of views at pixels `px` (COLMAP convention) of a
    frame `width` pixels wide whose outline depth map is `D` (S_outer's, or S_outer
    shrunk, see `Projector.outline_depth`): it falls towards that outline in the
    frame, where a fitted surface slightly larger than the head (ears, the crown in
    profile) takes the background's colour. `margin`: the distance to the outline,
    as a fraction of the frame's width, beyond which the weight is 1. Outside the
    outline the weight is `floor`."""
    h, w = D.shape
    inside = np.isfinite(D).astype(np.uint8)
    if margin <= 0:
        at = remap_points(inside.astype(np.float32), px * (w / width) - 0.5, cv2.INTER_NEAREST)
        return np.where(at[:, 0] > 0, 1.0, floor)
    inside = cv2.copyMakeBorder(inside, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    dt = cv2.distanceTransform(inside, cv2.DIST_L2, 3)[1:-1, 1:-1]
    d = remap_points(dt, px * (w / width) - 0.5, cv2.INTER_LINEAR)[:, 0]
    return np.clip(d / (margin * w), floor, 1.0)


def view_weight(cos: np.ndarray, dist: np.ndarray, d_ref: float, edge: np.ndarray) -> np.ndarray:
    """Blending weight of views, before the frame's sharpness: cos^4 of the viewing
    angle (the head-on view resolves the skin best and a misfit moves it least),
    (d_ref / d)^2 for distance, and the outline weight."""
    return cos**4 * (d_ref / dist) ** 2 * edge


def _frames_seen(job: _BlendJob, ids: list[int], reduced: bool):
    """(frame index, pose, visible points, pixels, cos, distance, outline weight,
    image) for each of the frames `ids` that sees any of the job's points."""
    for i in ids:
        fp = job.fps[i]
        D = job.depths[i]
        vis, px, cos, dist = observe(fp, job.surf, D, job.cfg)
        if len(vis):
            # S_outer shrunk: a view from outside its outline sees no skin (weight 0)
            floor = 0.0 if job.cfg.outline_inset_mm > 0 else 0.05
            ew = edge_weight(job.outlines[i], px, fp.width, job.cfg.edge_margin, floor)
            yield i, fp, vis, px, cos, dist, ew, _read(job.frames_dir / fp.name, reduced)


def _observe_sub(ids: list[int]) -> list[tuple]:
    """Pass 1 over frames `ids` on half-size frames: (frame, point indices, colours,
    cos, distance, sharpness, outline weight) per frame that sees any point."""
    job = _BLEND_JOB
    assert job is not None
    out = []
    for i, fp, vis, px, cos, dist, ew, img in _frames_seen(job, ids, reduced=True):
        scale = img.shape[1] / fp.width
        out.append((i, vis, sample(img, px, scale), cos, dist, sharpness(img, px, scale), ew))
    return out


def _accumulate(ids: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Weighted colour sums (3, N) and weights (N,) over frames `ids`, the number of
    views of each point (N,) and of views within SEEN_WITHIN_DEG of its normal (N,)."""
    job = _BLEND_JOB
    assert job is not None
    n = len(job.surf.points)
    acc = np.zeros((4, n))  # colour, then cos (the weighted mean viewing cosine)
    W = np.zeros(n)
    views = np.zeros(n, np.int32)
    square = np.zeros(n, np.int32)  # views within SEEN_WITHIN_DEG of the normal
    min_cos = np.cos(np.radians(SEEN_WITHIN_DEG))
    for i, _, vis, px, cos, dist, ew, img in _frames_seen(job, ids, reduced=False):
        rgb = sample(img, px) / job.gains[i]
        w = view_weight(cos, dist, job.d_ref, ew) * job.sharp_w[i]
        # a frame sees each point at most once (`observe`): plain indexed sums,
        # not bincounts over all n points per frame
        W[vis] += w
        for c in range(3):
            acc[c, vis] += w * rgb[:, c]
        acc[3, vis] += w * cos
        views[vis] += 1
        square[vis[(cos >= min_cos) & (w > 0)]] += 1
    return acc, W, views, square


def write_obj(
    obj: Path, vertices: np.ndarray, faces: np.ndarray, uv_corner: np.ndarray, texture: str
) -> None:
    """OBJ + MTL of a mesh with corner UVs (vertex positions in the caller's frame)."""
    uv, inv = np.unique(np.round(uv_corner.reshape(-1, 2), 6), axis=0, return_inverse=True)
    vt = inv.reshape(-1, 3) + 1
    fv = faces + 1
    mtl = obj.with_suffix(".mtl")
    lines = [f"mtllib {mtl.name}", "o head"]
    lines += [f"v {x:.5f} {y:.5f} {z:.5f}" for x, y, z in vertices]
    lines += [f"vt {u:.6f} {v:.6f}" for u, v in uv]
    lines += ["usemtl head"]
    lines += [f"f {a}/{d} {b}/{e} {c}/{f}" for (a, b, c), (d, e, f) in zip(fv, vt, strict=True)]
    obj.write_text("\n".join(lines) + "\n")
    mtl.write_text(f"newmtl head\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nd 1\nillum 1\nmap_Kd {texture}\n")


def vertex_colours(
    grid: TexelGrid, uv_corner: np.ndarray, faces: np.ndarray, image: np.ndarray, n_vertices: int
) -> np.ndarray:
    """(V, 3) colour per vertex: the padded texture at each of its corners, averaged."""
    S = grid.size
    uv = uv_corner.reshape(-1, 2)
    c = np.clip(uv[:, 0] * S - 0.5, 0, S - 1)
    r = np.clip((1 - uv[:, 1]) * S - 0.5, 0, S - 1)
    col = remap_points(image.astype(np.float32), np.c_[c, r], cv2.INTER_LINEAR)
    out = np.zeros((n_vertices, 3))
    cnt = np.bincount(faces.ravel(), minlength=n_vertices)
    for k in range(3):
        out[:, k] = np.bincount(faces.ravel(), weights=col[:, k], minlength=n_vertices)
    return out / np.maximum(cnt, 1)[:, None]


def textured_surface(
    outer_mm: np.ndarray, skin_mm: np.ndarray, skin_below_mm: float
) -> tuple[np.ndarray, np.ndarray]:
    """The surface the texture lies on (V, 3), model mm, and each vertex's share
    (V,) of the hair layer in it: S_final where S_outer stands less than
    `skin_below_mm` off it, S_outer from twice that, linear between (no step at
    the layer's edge). A layer that thin is within G's noise (a bald head's G
    stands on bumps of 1-2 mm): textured on it, the shading fit sees its bumpy
    normals, and the albedo error grows."""
    layer = outer_mm - skin_mm
    if skin_below_mm <= 0:
        return outer_mm.copy(), np.ones(len(outer_mm))
    d = np.linalg.norm(layer, axis=1)
    share = np.clip((d - skin_below_mm) / skin_below_mm, 0.0, 1.0)
    return skin_mm + share[:, None] * layer, share


def run(
    mesh: Path | str,
    poses_json: Path | str,
    frames_dir: Path | str,
    out_dir: Path | str,
    cfg: TextureConfig | None = None,
    model: MorphableModel | None = None,
    g_mesh: Path | str | None = None,
    skin_mesh: Path | str | None = None,
) -> dict[str, Any]:
    """Texture S_outer (`mesh`: model space, mm) from the video's frames, with
    colours taken on the dense mesh G (`g_mesh`, SfM frame) where it lies within
    `onto_g_mm` along the texel's normal. With `skin_mesh` (S_final), a hair layer
    thinner than `skin_below_mm` is textured on the skin (`textured_surface`)."""
    from headfit.texture import hairmap, scalpmap

    cfg = cfg or TextureConfig()
    t0 = time.perf_counter()
    frames_dir = Path(frames_dir)
    if model is None:
        model = load_model(cfg.model)
    model_path = None if cfg.model == "open" else cfg.model
    verts, faces = read_mesh(mesh)
    if len(verts) != model.n_vertices or not np.array_equal(faces, model.faces):
        raise InputError(mesh, f"not a mesh of model {model.name!r}'s topology")
    layer_share = layer_mm = None
    if skin_mesh is not None:
        skin, skin_faces = read_mesh(skin_mesh)
        if len(skin) != len(verts) or not np.array_equal(skin_faces, faces):
            raise InputError(skin_mesh, f"not a mesh of the topology of {mesh}")
        layer_mm = np.linalg.norm(verts - skin, axis=1)  # the hair layer's thickness
        verts, layer_share = textured_surface(
            verts.astype(np.float64), skin.astype(np.float64), cfg.skin_below_mm
        )
    uv_corner = uv_layout(model, model_path)
    grid = texel_grid(uv_corner, cfg.size)
    tex_idx = grid.index
    points, normals = surface_points(grid, verts, faces)
    # texels sorted by face (stable: raster order within a face)
    order = np.argsort(grid.face.ravel()[tex_idx], kind="stable")
    tex_idx, points, normals = tex_idx[order], points[order], normals[order]
    surf = Surface.of(points, normals, grid.face.ravel()[tex_idx], verts, faces)
    on_g = 0.0
    if g_mesh is not None and cfg.onto_g_mm > 0:
        gv, gf = g_in_model(g_mesh, poses_json)
        moved = onto_g(surf.points, surf.normals, gv, gf, cfg.onto_g_mm, cfg.threads)
        surf = surf.moved(moved)
        on_g = float((surf.slack > 0).mean())
    fps = load_poses(poses_json)
    step = cfg.frame_step
    if cfg.max_frames:
        step = max(step, -(-len(fps) // cfg.max_frames))
    fps = fps[::step]
    proj = Projector(verts, faces, cfg)
    t_setup = time.perf_counter() - t0

    # Pass 1: gains, sharpness and the light, on a subsample and half-size frames.
    sub = np.arange(0, len(points), cfg.gain_texel_step)
    depths = [proj.depth(fp) for fp in fps]  # kept for pass 2
    # without an inset the outline is S_outer's own: no second cast
    outlines = depths if proj.inset_scene is None else [proj.outline_depth(fp) for fp in fps]
    T = max(1, min(cfg.threads, len(fps)))
    strides = [list(range(k, len(fps), T)) for k in range(T)]
    global _BLEND_JOB
    _BLEND_JOB = _BlendJob(cfg, frames_dir, fps, surf.subset(sub), depths, outlines)
    try:
        obs = _map(_observe_sub, strides)
    finally:
        _BLEND_JOB = None
    obs = sorted((o for part in obs for o in part), key=lambda o: o[0])
    if not obs:
        raise InputError(poses_json, "no frame sees S_outer")
    sharp = np.zeros(len(fps))
    for i, _, _, _, _, sh, _ in obs:
        sharp[i] = sh
    obs_i = [o[1] for o in obs]
    obs_f = [np.full(len(o[1]), o[0]) for o in obs]
    obs_rgb = [o[2] for o in obs]
    d_ref = float(np.median([np.median(o[4]) for o in obs]))
    obs_w = [view_weight(o[3], o[4], d_ref, o[6]) for o in obs]
    sharp_w = np.clip(sharp / max(np.median(sharp[sharp > 0]), 1e-9), 0.2, 2.0)
    idx = np.concatenate(obs_i)
    fr = np.concatenate(obs_f)
    rgb = np.concatenate(obs_rgb)
    w = np.concatenate(obs_w) * sharp_w[fr]
    if cfg.exposure:
        gains, sub_colour = solve_gains(idx, fr, rgb, w, len(sub), len(fps))
    else:
        gains = np.ones((len(fps), 3))
        sub_colour = blend(idx, rgb, w, len(sub))
    # seen with some weight: a view from outside the inset outline has none
    seen_sub = np.bincount(idx, weights=w, minlength=len(sub)) > 0
    if not seen_sub.any():
        raise InputError(poses_json, "no frame sees S_outer inside its outline")
    light = None
    if cfg.delight == "lambert":
        cos_all = np.concatenate([o[3] for o in obs])
        sub_cos = blend(idx, np.repeat(cos_all[:, None], 3, axis=1), w, len(sub))[:, 0]
        n_sub = surf.normals[sub]
        light = fit_light(sub_colour[seen_sub], n_sub[seen_sub], sub_cos[seen_sub])
    t_pass1 = time.perf_counter() - t0 - t_setup

    # Pass 2: every texel, full-size frames; frames split over threads by a fixed
    # stride and summed in order, so the result does not depend on scheduling.
    _BLEND_JOB = _BlendJob(cfg, frames_dir, fps, surf, depths, outlines, gains, sharp_w, d_ref)
    try:
        parts = _map(_accumulate, strides)
    finally:
        _BLEND_JOB = None
    acc = sum(p[0] for p in parts).T
    W = sum(p[1] for p in parts)
    views = sum(p[2] for p in parts)
    square = sum(p[3] for p in parts)
    seen = W > 0
    raw = np.zeros((len(W), 3))
    raw[seen] = acc[seen, :3] / W[seen, None]
    view_cos = np.zeros(len(W))
    view_cos[seen] = acc[seen, 3] / W[seen]
    albedo = raw.copy()
    if light is not None:
        albedo[seen] = raw[seen] / shading(surf.normals[seen], light, view_cos[seen])[:, None]
    t_pass2 = time.perf_counter() - t0 - t_setup - t_pass1

    S = cfg.size
    cov = np.zeros(S * S, bool)
    cov[tex_idx[seen]] = True
    cov = cov.reshape(S, S)
    # seen squarely: by MIN_VIEWS frames within SEEN_WITHIN_DEG of the normal (the
    # crown's QC figure's rule); the scalp map marks the rest as unseen
    sq_cov = np.zeros(S * S, bool)
    sq_cov[tex_idx[seen & (square >= MIN_VIEWS)]] = True
    sq_cov = sq_cov.reshape(S, S)

    fill = pad_index(cov)

    def image(values: np.ndarray) -> np.ndarray:
        img = np.zeros((S * S, 3), np.float32)
        img[tex_idx[seen]] = values[seen]
        img = img.reshape(S, S, 3)
        return img if fill is None else img[fill]

    albedo_img = image(albedo)
    raw_img = image(raw)
    cos_img = image(np.repeat(view_cos[:, None], 3, axis=1))[..., 0]
    regions = {}
    tex_faces = grid.face.ravel()[tex_idx]
    for name, mask in model.regions.items():
        in_region = mask[faces[tex_faces]].all(axis=1)
        regions[name] = round(float(seen[in_region].mean()), 4) if in_region.any() else None
    smap = scalpmap.scalp_map(
        model,
        uv_corner,
        albedo_img,
        cov,
        cfg.scalp_map_size,
        cfg.scalp_map_max_deg,
        cos_img,
        squarely=sq_cov,
    )
    vcol = vertex_colours(grid, uv_corner, faces, albedo_img, len(verts))
    # hair or skin on the scalp map, against the skin of the subject's own face
    skin_face = hairmap.skin_vertices(model)[faces].all(axis=1)
    face_rgb = albedo[seen & skin_face[tex_faces]]
    hm, skin_rec = hairmap.hair_map(
        smap["image"],
        smap["seen_squarely"],
        scalpmap.points(smap["grid"], verts, faces),
        face_rgb,
        cfg.hair_k,
        cfg.skin_k,
        None if layer_mm is None else scalpmap.vertex_field(smap["grid"], layer_mm, faces),
        cfg.hair_layer_mm,
        cfg.patch_brighter_k,
        cfg.patch_min_mm2,
    )
    smap["hair_class"], smap["hair_confidence"] = hm.classes, hm.confidence
    zone_cov = hairmap.zone_coverage(hm, smap["zones"])
    summary = {
        "schema_version": SCHEMA_VERSION,
        "config": asdict(cfg),
        "mesh": str(mesh),
        "frame": "model space of S_outer, mm; texture v up (OBJ)",
        "skin_mesh": str(skin_mesh) if skin_mesh is not None else None,
        # vertices of the textured surface on S_final, on the full layer
        "surface_on_skin": round(float((layer_share == 0).mean()), 4)
        if layer_share is not None
        else None,
        "surface_on_layer": round(float((layer_share == 1).mean()), 4)
        if layer_share is not None
        else None,
        "frames_used": len(fps),
        "frame_step_used": step,
        "texels": int(len(tex_idx)),
        "coverage": round(float(seen.mean()), 4),
        "coverage_by_region": regions,
        "scalp_map_coverage": smap["coverage_fraction"],
        "crown_seen_fraction": smap["crown_seen_fraction"],
        # hair coverage per zone: % of the zone's decided area, the share of the
        # zone seen squarely, the seen share left undecided (headfit.texture.hairmap)
        "scalp_zones": {"zones": zone_cov, "skin": skin_rec, "classes": list(hairmap.CLASSES)},
        "views_per_texel_median": float(np.median(views[seen])) if seen.any() else 0.0,
        "on_g_fraction": round(on_g, 4),
        "on_g_offset_mm_median": round(float(np.median(surf.slack[surf.slack > 0])), 3)
        if on_g
        else None,
        "gains": {
            "min": np.round(gains.min(axis=0), 4).tolist(),
            "max": np.round(gains.max(axis=0), 4).tolist(),
            "per_frame": np.round(gains, 4).tolist(),
        },
        "sharpness_weight": {"min": float(sharp_w.min()), "max": float(sharp_w.max())},
        "light": light,
        "seconds": {
            "setup": round(t_setup, 2),
            "gains_and_light": round(t_pass1, 2),
            "blend": round(t_pass2, 2),
        },
    }
    with atomic.atomic_dir(out_dir) as tmp:
        write_png(tmp / "texture.png", to_u8(albedo_img))
        write_png(tmp / "texture_raw.png", to_u8(raw_img))
        write_png(tmp / "coverage.png", cov.astype(np.uint8) * 255)
        write_obj(tmp / "head.obj", verts, faces, uv_corner, "texture.png")
        write_ply(tmp / "surface.ply", verts, faces)
        write_ply(tmp / "head_colours.ply", verts, faces, to_u8(vcol))
        scalpmap.write(tmp, smap)
        summary["seconds"]["total"] = round(time.perf_counter() - t0, 2)
        atomic.write_json(tmp / "summary.json", summary)
    log.info(
        "texture: %d frames, coverage %.1f%% (scalp_top %s), %.1f s",
        len(fps),
        100 * summary["coverage"],
        regions.get("scalp_top"),
        summary["seconds"]["total"],
    )
    return summary
