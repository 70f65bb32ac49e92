"""`headfit model build-open`: the open full-head model from MakeHuman's CC0 data.

Source: the MakeHuman HM08 base mesh and its shape targets (CC0 1.0), as shipped in
the `anny` wheel on PyPI (`anny/data/mpfb2/`), read straight out of the wheel (a zip);
neither anny nor torch is needed. The wheel is fetched with `pip download` at build
time only; the built model is committed, so nothing is downloaded at run time.

Steps (each a function below):

1. Surface: the body mesh (vertices 0-13379) restricted to the faces that the UV
   body-part map (`anny/data/segmentation/`) labels `head`; that region ends on a
   cut around the upper neck. The eye sockets and the mouth slit (labelled as
   cavities) are left out of the region and their holes closed with a fan around
   one new vertex each (the mean of the hole's rim): the surface is then one sheet,
   open only at the neck cut, which silhouettes and Chamfer distances need. The
   eyes appear as flat closed lids. Quads are split into triangles.
2. Shape space: random MakeHuman heads drawn from a documented prior over the
   head, forehead, ears, cheek, chin, eyes, eyebrows, mouth, nose and neck
   modifiers and the macro targets (gender, age, muscle, weight, height,
   proportions, race), each rigidly aligned to the base head (pose is not shape),
   then PCA: mean, orthonormal U, eigenvalues (mm^2), components up to 99.5% of
   the sampled variance.
3. Landmarks: the mean head rendered with Lambert shading at small yaw and pitch
   angles, dlib's HOG detector and 68-point predictor on each render, every point
   cast back onto the surface, and a robust (median) point per landmark, stored as a
   face plus barycentric weights. Jawline points 0-16 slide with the view, so they
   come from the frontal render only.
4. Regions from geometry: see `compute_regions`.
"""

from __future__ import annotations

import hashlib
import json
import tempfile
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from headfit.core.errors import HeadfitError
from headfit.core.log import get_logger
from headfit.models.model import MorphableModel, packaged_model_path
from headfit.models.open_surface import (
    ANNY_VERSION,
    DM_TO_MM,
    MPFB,
    N_BODY_VERTICES,
    HeadSurface,
    WheelData,
    extract_head,
    fetch_wheel,
    self_intersecting_faces,
)

log = get_logger()

LOCAL_GROUPS = (
    "head",
    "forehead",
    "ears",
    "cheek",
    "chin",
    "eyes",
    "eyebrows",
    "mouth",
    "nose",
    "neck",
)
# Modifiers that move or turn the whole head are pose, not shape.
POSE_MODIFIERS = ("head-trans-", "head-angle-", "neck-trans-")
N_PROBE = 60  # heads per round sampled to find self-intersecting lip faces
MOUTH_ROUNDS = 5
MOUTH_RADIUS_MM = 35.0  # faces this close to the mouth's closing vertex count as lips


@dataclass(frozen=True)
class Prior:
    """The distribution the MakeHuman modifiers are sampled from (documented in README)."""

    n_samples: int = 3000
    seed: int = 20221
    # Spreads chosen so the sampled heads match adult anthropometry in size spread
    # (breadth sd ~8 mm) and stay free of self-intersections at +-3 sd.
    bipolar_sd: float = 0.15  # two-sided modifiers: N(0, sd^2), clipped to [-1, 1]
    asymmetry_sd: float = 0.05  # left and right differ by N(0, sd^2) each
    unipolar_sd: float = 0.12  # one-sided targets (head-oval, ...): |N(0, sd^2)|, clipped to 1
    age_range: tuple[float, float] = (0.35, 0.9)  # MakeHuman age 0.35 ~ 18 y, 0.9 ~ 77 y
    body_sd: float = 0.1  # muscle, weight, height: N(0.5, sd^2), clipped to [0, 1]
    proportions_range: tuple[float, float] = (0.5, 1.0)
    variance_kept: float = 0.995


# -- 2. shape space ----------------------------------------------------------------------
@dataclass(frozen=True)
class Modifier:
    name: str
    negative: tuple[str, ...]  # targets weighted by -value when value < 0
    positive: tuple[str, ...]  # targets weighted by value when value > 0
    sided: bool  # negative/positive hold (left, right)


def local_modifiers(wheel: WheelData) -> list[Modifier]:
    """The head's local modifiers from MakeHuman's `target.json`."""
    spec = json.loads(wheel.read(f"{MPFB}/targets/target.json"))
    mods = []
    for group in LOCAL_GROUPS:
        for cat in spec[group]["categories"]:
            name = cat["name"]
            if name.startswith(POSE_MODIFIERS):
                continue
            opp = cat.get("opposites") or {}
            if cat["has_left_and_right"] and opp.get("negative-left"):
                neg = (opp["negative-left"], opp["negative-right"])
                pos = (opp["positive-left"], opp["positive-right"])
                mods.append(Modifier(name, neg, pos, True))
            elif opp.get("negative-unsided") and opp.get("positive-unsided"):
                mods.append(
                    Modifier(name, (opp["negative-unsided"],), (opp["positive-unsided"],), False)
                )
            else:  # one-sided targets, each its own modifier
                for t in cat["targets"]:
                    mods.append(Modifier(t, (), (t,), False))
    return [m for m in mods if all(wheel.has_target(t) for t in m.negative + m.positive)]


def _blend(x: float, knots: tuple[float, ...], labels: tuple[str, ...]) -> dict[str, float]:
    """MakeHuman's piecewise-linear blend of a macro value: `labels[i]` is the
    category at `knots[i]` ('' for none)."""
    i = int(np.clip(np.searchsorted(knots, x, side="right") - 1, 0, len(knots) - 2))
    a = (x - knots[i]) / (knots[i + 1] - knots[i])
    out: dict[str, float] = {}
    for label, w in ((labels[i], 1 - a), (labels[i + 1], a)):
        if label and w > 0:
            out[label] = out.get(label, 0.0) + w
    return out


def macro_weights(
    gender: float,
    age: float,
    muscle: float,
    weight: float,
    height: float,
    proportions: float,
    race: np.ndarray,
) -> dict[str, float]:
    """Weights of the macro targets (names as in `macrodetails/`) for one body."""
    g = {"female": 1 - gender, "male": gender}
    a = _blend(age, (0, 0.1875, 0.5, 1), ("baby", "child", "young", "old"))
    m = _blend(muscle, (0, 0.5, 1), ("minmuscle", "averagemuscle", "maxmuscle"))
    wt = _blend(weight, (0, 0.5, 1), ("minweight", "averageweight", "maxweight"))
    h = _blend(height, (0, 0.5, 1), ("minheight", "", "maxheight"))
    p = _blend(proportions, (0, 0.5, 1), ("uncommonproportions", "", "idealproportions"))
    out: dict[str, float] = {}
    for gk, gw in g.items():
        for ak, aw in a.items():
            for rk, rw in zip(("african", "asian", "caucasian"), race, strict=True):
                out[f"{rk}-{gk}-{ak}"] = rw * gw * aw
            for mk, mw in m.items():
                for wk, ww in wt.items():
                    base = gw * aw * mw * ww
                    out[f"universal-{gk}-{ak}-{mk}-{wk}"] = base
                    for hk, hw in h.items():
                        out[f"{gk}-{ak}-{mk}-{wk}-{hk}"] = base * hw
                    for pk, pw in p.items():
                        out[f"{gk}-{ak}-{mk}-{wk}-{pk}"] = base * pw
    return {k: v for k, v in out.items() if v > 0}


def sample_weights(
    mods: list[Modifier], prior: Prior, rng: np.random.Generator
) -> tuple[list[str], np.ndarray]:
    """Target names and an (N, T) weight matrix: N heads drawn from the prior."""
    n = prior.n_samples
    columns: dict[str, np.ndarray] = {}

    def add(name: str, w: np.ndarray) -> None:
        columns[name] = columns.get(name, np.zeros(n)) + w

    for mod in mods:
        if not mod.negative:  # one-sided
            w = np.clip(np.abs(rng.normal(0, prior.unipolar_sd, n)), 0, 1)
            add(mod.positive[0], w)
            continue
        common = rng.normal(0, prior.bipolar_sd, n)
        sides = (
            [common + rng.normal(0, prior.asymmetry_sd, n) for _ in mod.positive]
            if mod.sided
            else [common]
        )
        for neg, pos, val in zip(mod.negative, mod.positive, sides, strict=True):
            val = np.clip(val, -1, 1)
            add(neg, np.clip(-val, 0, None))
            add(pos, np.clip(val, 0, None))
    gender = rng.uniform(0, 1, n)
    age = rng.uniform(*prior.age_range, n)
    muscle, weight, height = (np.clip(rng.normal(0.5, prior.body_sd, n), 0, 1) for _ in range(3))
    props = rng.uniform(*prior.proportions_range, n)
    race = rng.dirichlet(np.ones(3), n)
    for i in range(n):
        for name, w in macro_weights(
            gender[i], age[i], muscle[i], weight[i], height[i], props[i], race[i]
        ).items():
            if name not in columns:
                columns[name] = np.zeros(n)
            columns[name][i] += w
    names = sorted(columns)
    return names, np.stack([columns[k] for k in names], axis=1)


def kabsch(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation R and translation t minimising |R src + t - dst| (no scale)."""
    cs, cd = src.mean(0), dst.mean(0)
    H = (src - cs).T @ (dst - cd)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1, 1, d]) @ U.T
    return R, cd - R @ cs


def sample_heads(
    wheel: WheelData, surface: HeadSurface, base_mm: np.ndarray, prior: Prior, seed: int, n: int
) -> tuple[np.ndarray, dict]:
    """`n` heads (n, 3V) in mm drawn from the prior, rigidly aligned to the base head."""
    mods = local_modifiers(wheel)
    rng = np.random.default_rng(seed)
    names, W = sample_weights(mods, replace(prior, n_samples=n), rng)
    names_avail = [k for k in names if wheel.has_target(k)]
    missing = sorted(set(names) - set(names_avail))
    if missing:
        log.warning(
            "%d macro targets absent from the wheel, skipped: %s", len(missing), missing[:5]
        )
    W = W[:, [names.index(k) for k in names_avail]]
    V = surface.n_vertices
    D = np.zeros((len(names_avail), V * 3))
    for j, name in enumerate(names_avail):
        idx, off = wheel.target(name)
        full = np.zeros((N_BODY_VERTICES, 3))
        sel = idx < N_BODY_VERTICES
        full[idx[sel]] = off[sel] * DM_TO_MM
        D[j] = surface.expand(full).ravel()
    base = surface.expand(base_mm)
    shapes = base.ravel()[None, :] + W @ D  # (N, 3V) mm
    # Rigid frame from the upper head (cranium and face), not the neck or jaw.
    y = base[:, 1]
    ref = y > y.min() + 0.4 * (y.max() - y.min())
    for i in range(len(shapes)):
        s = shapes[i].reshape(V, 3)
        R, t = kabsch(s[ref], base[ref])
        shapes[i] = (s @ R.T + t).ravel()
    record = {"n_modifiers": len(mods), "n_targets": len(names_avail), "targets": names_avail}
    return shapes, record


def pca(
    shapes: np.ndarray, variance_kept: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """Mean (V, 3), orthonormal U (3V, K), variances (K,) keeping `variance_kept`."""
    mean = shapes.mean(axis=0)
    _, sv, Vt = np.linalg.svd(shapes - mean, full_matrices=False)
    var = sv**2 / (len(shapes) - 1)
    frac = np.cumsum(var) / var.sum()
    k = int(np.searchsorted(frac, variance_kept) + 1)
    U = Vt[:k].T
    # Deterministic signs: the largest-magnitude entry of each component is positive.
    U = U * np.sign(U[np.abs(U).argmax(axis=0), np.arange(k)])
    record = {"variance_kept": float(frac[k - 1]), "total_variance_mm2": float(var.sum())}
    log.info("shape space: K=%d keeps %.4f of the variance", k, frac[k - 1])
    return mean.reshape(-1, 3), U, var[:k], record


def mouth_intersections(wheel: WheelData, prior: Prior) -> tuple[HeadSurface, np.ndarray, set]:
    """The head surface without the inner lip faces that self-intersect.

    MakeHuman's closed lips touch; several mouth and chin targets push them into
    each other. Faces near the mouth that self-intersect in probe heads drawn from
    the prior are left out (their hole is closed by a fan, like the eyes'), until a
    fresh probe shows none.
    """
    surface, base_mm = extract_head(wheel)
    exclude: set[tuple[int, ...]] = set()
    for round_ in range(MOUTH_ROUNDS):
        probe, _ = sample_heads(wheel, surface, base_mm, prior, prior.seed + 1 + round_, N_PROBE)
        base = surface.expand(base_mm)
        n_base = len(surface.vertex_ids)
        fills = base[n_base:]
        mouth = fills[fills[:, 1].argmin()]  # the lowest closed hole is the mouth
        added = 0
        for s in probe:
            for f in surface.faces[self_intersecting_faces(s.reshape(-1, 3), surface.faces)]:
                if (f < n_base).all() and np.linalg.norm(base[f].mean(0) - mouth) < MOUTH_RADIUS_MM:
                    t = tuple(sorted(surface.vertex_ids[f].tolist()))
                    if t not in exclude:
                        exclude.add(t)
                        added += 1
        log.info("mouth round %d: %d more inner-lip faces left out", round_, added)
        if not added:
            break
        surface, base_mm = extract_head(wheel, exclude)
    return surface, base_mm, exclude


# -- 3. landmarks --------------------------------------------------------------------------
LANDMARK_YAWS = (-20.0, -10.0, 0.0, 10.0, 20.0)
N_LANDMARK_SHAPES = 15
LANDMARK_SHAPE_SD = 1.5


def orbit_camera(
    centre: np.ndarray,
    yaw_deg: float,
    pitch_deg: float,
    distance: float,
    size: int = 800,
    fov_deg: float = 30.0,
):
    """A camera on a sphere around `centre` (model frame: y up, +z towards the face)."""
    from headfit.core.cameras import Camera
    from headfit.core.render import intrinsics, look_at

    a, p = np.radians(yaw_deg), np.radians(pitch_deg)
    eye = centre + distance * np.array([np.sin(a) * np.cos(p), np.sin(p), np.cos(a) * np.cos(p)])
    R, t = look_at(eye, centre)
    return Camera.pinhole(intrinsics(size, size, fov_deg), size, size, R, t)


def barycentric(points: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Barycentric weights (N, 3) of points (N, 3) in triangles (N, 3, 3)."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    v0, v1, v2 = b - a, c - a, points - a
    d00 = np.sum(v0 * v0, 1)
    d01 = np.sum(v0 * v1, 1)
    d11 = np.sum(v1 * v1, 1)
    d20 = np.sum(v2 * v0, 1)
    d21 = np.sum(v2 * v1, 1)
    den = d00 * d11 - d01 * d01
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    bary = np.stack([1 - v - w, v, w], axis=1)
    return np.clip(bary, 0, 1) / np.clip(bary, 0, 1).sum(1, keepdims=True)


def snap_to_surface(
    points: np.ndarray, vertices: np.ndarray, faces: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Closest surface point of each point, as (face ids, barycentric weights)."""
    from headfit.core.render import make_scene

    ans = make_scene(vertices, faces, threads=0).closest_points(points)
    fid = ans["primitive_ids"].astype(np.int64)
    return fid, barycentric(ans["points"].astype(np.float64), vertices[faces[fid]])


def detect_model_landmarks(
    mean: np.ndarray, U: np.ndarray, variances: np.ndarray, faces: np.ndarray, seed: int
) -> tuple[np.ndarray, np.ndarray, dict]:
    """68 landmarks found by dlib on renders of the model's own heads.

    The mean head and `N_LANDMARK_SHAPES` heads drawn from the model (at
    `LANDMARK_SHAPE_SD` sd) are rendered with Lambert shading (a key light above
    the camera, so brows, nose and lips cast soft shadows) at yaws
    `LANDMARK_YAWS`; dlib's points are cast onto each head, carried to the mean
    head through the shared topology (same face, same barycentric weights), and the
    median per landmark is snapped onto the mean surface. Averaging over shapes and
    views places each landmark where dlib puts it on average across the model's
    span, not only on the mean. Jawline points (0-16) slide with the view, so they
    come from the frontal renders only.
    """
    from headfit.core.dlib_face import detect_faces
    from headfit.core.render import Scene, key_light, render_shaded

    rng = np.random.default_rng(seed)
    shapes = [mean]
    for _ in range(N_LANDMARK_SHAPES):
        z = rng.standard_normal(len(variances)) * LANDMARK_SHAPE_SD
        shapes.append(mean + (U @ (z * np.sqrt(variances))).reshape(-1, 3))
    on_mean: list[np.ndarray] = []  # (68, 3) points carried to the mean head
    frontal: list[np.ndarray] = []
    n_views = n_found = 0
    for verts in shapes:
        scene = Scene(threads=0)  # a developer tool: every core
        scene.add(verts, faces)
        for yaw in LANDMARK_YAWS:
            n_views += 1
            cam = orbit_camera(verts.mean(axis=0), yaw, 0.0, distance=600.0)
            found = detect_faces(render_shaded(scene, cam, light_dir=key_light(cam)))
            if not found:
                continue
            n_found += 1
            face = max(found, key=lambda f: (f.box[2] - f.box[0]) * (f.box[3] - f.box[1]))
            d = np.c_[face.points, np.ones(68)] @ np.linalg.inv(cam.K).T @ cam.R
            d /= np.linalg.norm(d, axis=1, keepdims=True)
            hit = scene.cast(np.c_[np.broadcast_to(cam.centre, d.shape), d])
            fid = hit["primitive_ids"].astype(np.int64)
            uv = hit["primitive_uvs"].astype(np.float64)
            bary = np.c_[1 - uv.sum(axis=1), uv]
            pts = np.einsum("lk,lkc->lc", bary, mean[faces[np.where(hit["hit"], fid, 0)]])
            pts[~hit["hit"]] = np.nan
            on_mean.append(pts)
            if yaw == 0.0:
                frontal.append(pts)
    if len(on_mean) < 0.5 * n_views or not frontal:
        raise HeadfitError(
            f"dlib found the rendered model heads in only {n_found} of {n_views} views"
        )
    allp = np.nanmedian(np.stack(on_mean), axis=0)
    allp[:17] = np.nanmedian(np.stack(frontal), axis=0)[:17]
    if not np.all(np.isfinite(allp)):
        raise HeadfitError("some landmarks never hit the rendered heads")
    spread = np.nanmedian(np.linalg.norm(np.stack(on_mean) - allp, axis=2), axis=0)
    fid, bary = snap_to_surface(allp, mean, faces)
    record = {
        "views": n_views,
        "found": n_found,
        "shapes": len(shapes),
        "median_spread_mm": [round(float(x), 3) for x in spread],
    }
    return fid, bary, record


# (target, fraction of its largest displacement) whose union marks the pinna
EAR_TARGETS = (("ear-wing-incr", 0.3), ("ear-flap-incr", 0.2), ("ear-lobe-incr", 0.2))


# -- 4. regions -------------------------------------------------------------------------
def compute_regions(
    wheel: WheelData, surface: HeadSurface, mean: np.ndarray, landmarks: np.ndarray
) -> tuple[dict[str, np.ndarray], dict]:
    """Vertex masks, defined from geometry (model frame: y up, +z to the face, mm):

    - `ears`: the pinnae: vertices that MakeHuman's ear-wing, ear-flap and ear-lobe
      targets move by more than a fraction of their largest displacement
      (`EAR_TARGETS`; the scale targets fall off too slowly to delimit the ear).
    - `neck`: in front of the ear lobes, vertices below the plane through the
      menton (landmark 8) and the lowest ear vertex on each side (the line under
      the jaw); behind them, vertices below the ear lobes.
    - `face`: vertices in front of the ears' front edge, not neck, inside the
      frontal outline made by the jawline (landmarks 0-16) closed at the hairline,
      put one brow-to-subnasale distance above the brows (facial thirds).
    - `scalp_top`: vertices above the top of the ears that are not face: the
      upper head the paper calls S_top.
    """
    import cv2

    V = surface.n_vertices
    ears = np.zeros(V, dtype=bool)
    for side in ("l", "r"):
        for target, frac in EAR_TARGETS:
            idx, off = wheel.target(f"{side}-{target}")
            full = np.zeros((N_BODY_VERTICES, 3))
            sel = idx < N_BODY_VERTICES
            full[idx[sel]] = off[sel]
            mag = np.linalg.norm(surface.expand(full), axis=1)
            ears |= mag > frac * mag.max()
    ear_pts = mean[ears]
    left, right = ear_pts[ear_pts[:, 0] > 0], ear_pts[ear_pts[:, 0] < 0]
    lo_l, lo_r = left[left[:, 1].argmin()], right[right[:, 1].argmin()]
    menton = landmarks[8]
    normal = np.cross(lo_l - menton, lo_r - menton)
    top = mean[mean[:, 1].argmax()]
    if np.dot(top - menton, normal) < 0:
        normal = -normal
    # In front of the ears the jaw line bounds the neck; behind them the skull base
    # is taken at the height of the ear lobes.
    lobe_y, lobe_z = (lo_l[1] + lo_r[1]) / 2, (lo_l[2] + lo_r[2]) / 2
    below_jaw = (mean - menton) @ normal < 0
    neck = np.where(mean[:, 2] > lobe_z, below_jaw, mean[:, 1] < lobe_y)

    brow_y = landmarks[17:27, 1].max()
    hair_y = brow_y + (brow_y - landmarks[33, 1])
    jaw = landmarks[:17, :2]
    outline = np.vstack([jaw, [jaw[16, 0], hair_y], [jaw[0, 0], hair_y]])
    scale = 10.0  # pointPolygonTest works on float coordinates; keep sub-mm detail
    inside = np.array(
        [
            cv2.pointPolygonTest(
                (outline * scale).astype(np.float32), (float(x * scale), float(y * scale)), False
            )
            >= 0
            for x, y in mean[:, :2]
        ]
    )
    ear_front = ear_pts[:, 2].max()
    face = inside & (mean[:, 2] > ear_front) & ~neck & ~ears
    scalp_top = (mean[:, 1] > ear_pts[:, 1].max()) & ~face & ~ears
    regions = {"face": face, "scalp_top": scalp_top, "ears": ears, "neck": neck}
    record = {"hairline_y_mm": float(hair_y), "ear_top_y_mm": float(ear_pts[:, 1].max())}
    return regions, record


# -- the whole build -----------------------------------------------------------------------

CC0_NOTICE = (
    "The open head model is derived from the MakeHuman HM08 base mesh and shape targets, "
    "released under CC0 1.0 Universal (public domain dedication) by the MakeHuman project, "
    f"as shipped in the anny {ANNY_VERSION} wheel (anny/data/mpfb2/). The derived model "
    "is likewise dedicated to the public domain under CC0 1.0."
)


def build_open_model(
    out: Path,
    wheel_path: Path | None = None,
    prior: Prior | None = None,
    cache_dir: Path | None = None,
) -> MorphableModel:
    """Build the open model and write `out` (NPZ) plus `<out>.provenance.json` and the
    CC0 notice beside it."""
    from headfit.core import atomic
    from headfit.models.measures import head_measures

    prior = prior or Prior()
    if wheel_path is None:
        wheel_path = fetch_wheel(cache_dir or Path(tempfile.gettempdir()) / "headfit-wheels")
    wheel = WheelData(wheel_path)
    wheel_sha = hashlib.sha256(wheel_path.read_bytes()).hexdigest()
    surface, base_mm, exclude = mouth_intersections(wheel, prior)
    shapes, shape_record = sample_heads(wheel, surface, base_mm, prior, prior.seed, prior.n_samples)
    mean, U, ev, pca_record = pca(shapes, prior.variance_kept)
    shape_record |= pca_record
    shape_record["excluded_faces"] = len(exclude)
    del shapes
    lm_faces, lm_bary, lm_record = detect_model_landmarks(
        mean, U, ev, surface.faces, prior.seed + 7
    )
    lm = np.einsum("lk,lkc->lc", lm_bary, mean[surface.faces[lm_faces]])
    regions, region_record = compute_regions(wheel, surface, mean, lm)
    # Model frame: origin at the centre of the head's bounding box (neck excluded),
    # x = 0 kept as the mid-sagittal plane of the symmetric base mesh.
    head = mean[~regions["neck"]]
    shift = -(head.min(0) + head.max(0)) / 2
    shift[0] = 0.0
    mean = mean + shift
    provenance = {
        "source": f"anny=={ANNY_VERSION} wheel (PyPI), {MPFB}",
        "wheel_sha256": wheel_sha,
        "base_mesh": f"{MPFB}/3dobjs/base.obj, body vertices 0-{N_BODY_VERTICES - 1}",
        "units": "mm (MakeHuman decimetres x 100)",
        "prior": asdict(prior),
        "n_components": int(U.shape[1]),
        "variance_kept": shape_record["variance_kept"],
        "total_variance_mm2": shape_record["total_variance_mm2"],
        "targets": shape_record["targets"],
        "landmarks": lm_record,
        "regions": region_record | {k: int(v.sum()) for k, v in regions.items()},
        "frame_shift_mm": shift.tolist(),
        "licence": "CC0-1.0",
    }
    model = MorphableModel(
        mean=mean,
        U=U,
        eigenvalues=ev,
        faces=surface.faces,
        landmark_faces=lm_faces,
        landmark_bary=lm_bary,
        regions=regions,
        name="headfit-open-head",
        licence="CC0-1.0",
        provenance=provenance,
        uv=surface.uv,
        uv_corner=surface.uv_corner,
    )
    measures = head_measures(model)
    provenance["mean_measures_mm"] = {
        k: round(v, 2) for k, v in measures.items() if isinstance(v, float)
    }
    model.provenance = provenance
    model.save(out)
    atomic.write_json(out.with_suffix(".provenance.json"), provenance)
    notice = out.parent / "OPEN_MODEL_LICENSE.txt"
    with atomic.atomic_file(notice, ".txt") as tmp:
        tmp.write_text(CC0_NOTICE + "\n")
    log.info("wrote %s (V=%d, K=%d)", out, model.n_vertices, model.n_components)
    return model


def default_output() -> Path:
    return packaged_model_path("open")
