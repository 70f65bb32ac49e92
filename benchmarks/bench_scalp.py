"""Hair coverage per scalp zone against the truth: the haired benchmark subjects of
`bench_hair.py` (seed 1 with no hair and with four styles; 250 frames at 1080p,
the real-capture defaults), their reconstructions and fits reused from its cache.

The texture stage is run again on each (S_outer, S_final under it) and its hair
map read per zone (`texture/summary.json` -> `scalp_zones`). The truth is the
synthetic subject's hair/skin mask (`truth/hair.npz`, per model vertex) read at the
scalp map's pixels. Per style and zone: the measured hair coverage (% of the
decided area), the truth over the same decided pixels, over every pixel the map saw
squarely and over the whole zone, the zone's seen share and undecided share; the
viewed truth (below) also over the seen area, undecided pixels included.
Beside it two truths read where each pixel lies on the head, not at its model
vertex (the fit's vertices slide over the skull by some mm): the viewed truth
(`viewed_truth`), what the true cameras see through the pixel's point (carried into
the truth frame) on what the synthesiser renders (the hair's shell over the layer's
faces, the skin elsewhere), and the placed truth (`placed_truth`), the nearest face
of that surface. They differ where S_outer bridges a step of the hair (the edge
of a bald patch, the hairline): there the pixel lies in the air, and what it shows
is what the cameras see through it.

Visits: the short-haired subject filmed with a pass over the top of the head
(`--top-pass 0.2`: an orbit at eye level never sees the crown squarely), then again
(session 2: another camera path and light, the same pass): unchanged, with its
crown thinned to skin (`--hair thin_crown`), and with its hairline receded by 10 mm
at the front and the temples (`--hair-recede-mm 10`), each compared with session 1
(`headfit compare`, over the area both visits decided). Per pair and zone: the
measured change in coverage and its bound, and the true change (each truth over
the area both visits decided, and the vertex truth over the whole zone); per pair
each visit's own coverage against the viewed and the placed truth, and the bald
patches' area
against the true skin that lost its hair.

Targets, against the viewed truth (the placed and the vertex truth are recorded
beside it: the vertex truth misplaces the hair by as much as the fit's vertices
slide, 7.97 points on the close crop's temple and a 2,500 mm^2 bald patch shifted
across the vertex zone's border; the placed truth gives the rim of a bald patch,
which S_outer bridges and the cameras see as skin, to the hair beside it):
the bald subject reads at most 3% hair in every zone; each zone's coverage within 5
points of the truth over its decided pixels, on every haired style and every visit
(zones where fewer than 2% of the zone's area was decided are not judged); no zone
of the unchanged pair beyond its bound; the thinned crown found in the vertex zone
and the receded hairline in the frontal zone (beyond their bounds, losing hair),
each change within 5 points of the true one.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from bench_fit import fit_subject, reconstruct  # noqa: E402
from bench_hair import STYLES  # noqa: E402
from common import headfit, parser, paths, run_cases, run_timed, write  # noqa: E402

from headfit.models.zones import ZONES  # noqa: E402

MIN_DECIDED = 0.02  # of a zone's area, to judge its coverage
# the viewed truth (`viewed_truth`): cameras per video, the least cosine of a view,
# how far before a pixel's point a ray may stop and still see it (mm)
VIEWED_CAMERAS = 60
VIEWED_MIN_COS = 0.05
VIEWED_OCCLUDED_MM = 15.0
TOP = ("--top-pass", "0.2")
SHORT = ("--hair", "short", "--hair-colour", "dark", *TOP)
PAIRS = {  # session 2 of the short-haired subject
    "unchanged": SHORT,
    "thinned_crown": ("--hair", "thin_crown", "--hair-colour", "dark", *TOP),
    "receded": (*SHORT, "--hair-recede-mm", "10"),
}
# where each pair's change was made
CHANGED = {"thinned_crown": ("vertex",), "receded": ("frontal",)}


def true_mask(work: Path, video: Path) -> dict[str, np.ndarray]:
    """The true hair mask at the scalp map's pixels, with the map's classes, zones
    and the pixels' areas on the textured surface (mm^2)."""
    from headfit.core.geometry import vertex_normals
    from headfit.core.meshio import read_mesh
    from headfit.models.model import load_model
    from headfit.texture import hairmap, scalpmap

    model = load_model("open")
    smap = scalpmap.load(work / "texture")
    grid = scalpmap.map_grid(model, smap["zones"].shape[0], float(smap["max_deg"]))
    hair_npz = video / "truth" / "hair.npz"
    covered = (
        np.load(hair_npz)["covered"].astype(float)
        if hair_npz.is_file()
        else np.zeros(model.n_vertices)
    )
    surf, faces = read_mesh(work / "texture" / "surface.ply")
    field = scalpmap.vertex_field(grid, covered, model.faces)
    pts = scalpmap.points(grid, surf, faces)
    normals = scalpmap.points(grid, vertex_normals(surf, faces), faces)
    placed, viewed = located_truths(work, video, pts, normals, covered > 0.5)
    return {
        "truth": field > 0.5,
        # the layer as the synthesiser draws it: on faces whose three vertices are
        # covered (what a view from above sees of a bald patch)
        "truth_layer": field > 0.999,
        "truth_placed": placed,
        # where no camera saw a pixel the placed truth stands in
        "truth_viewed": np.where(np.isfinite(viewed), viewed > 0.5, placed),
        "hair_class": smap["hair_class"],
        "zones": smap["zones"],
        "area": hairmap.pixel_areas(pts),
    }


def located_truths(
    work: Path, video: Path, points_mm: np.ndarray, normals: np.ndarray, covered: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The placed and the viewed truth (`placed_truth`, `viewed_truth`) at the map's
    pixels (points and normals of the textured surface, (S, S, 3), model space),
    from the true hair mask per model vertex `covered` (V,)."""
    from headfit.texture.truth import model_to_truth

    on = np.isfinite(points_mm).all(axis=2) & np.isfinite(normals).all(axis=2)
    if not covered.any():  # a bald subject (no outer surface)
        return np.zeros(on.shape, bool), np.where(on, 0.0, np.nan)
    fit = work / "fit" / "poses.json"
    to_truth = model_to_truth(fit, work / "sfm", work / "frames.json", video)
    scene, is_hair = rendered_truth(video, covered)
    q = to_truth.apply(points_mm[on].astype(np.float64))
    n = normals[on] @ to_truth.R.T
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    placed, viewed = np.zeros(on.shape, bool), np.full(on.shape, np.nan)
    placed[on] = placed_truth(scene, is_hair, q)
    viewed[on] = viewed_truth(scene, is_hair, q, n, video)
    return placed, viewed


def placed_truth(scene, is_hair: np.ndarray, points_mm: np.ndarray) -> np.ndarray:
    """(N,) bool: the true hair where each point (N, 3; truth frame, mm) lies on the
    head: the nearest face of the rendered truth (`rendered_truth`: scene and which
    faces are hair). Read where the map's pixel shows, not at its model vertex: a
    fit whose vertices slide over the skull by some mm moves the map's vertices,
    not the place it shows."""
    import open3d as o3d

    face = scene.compute_closest_points(o3d.core.Tensor(points_mm.astype(np.float32)))
    return is_hair[face["primitive_ids"].numpy().astype(np.int64)]


def rendered_truth(video: Path, covered: np.ndarray):
    """What the synthesiser renders, as a raycasting scene (truth frame, mm): the
    hair's shell over the layer's faces (at the outer surface) and the skin
    elsewhere, with no wall between them; and (F,) bool, which of its faces are hair."""
    import open3d as o3d

    from headfit.core.meshio import read_mesh

    outer, tf = read_mesh(video / "truth" / "outer.ply")
    skin, _ = read_mesh(video / "truth" / "mesh.ply")
    layer = covered[tf].all(axis=1)
    tv = np.concatenate([outer, skin])
    tf = np.concatenate([tf[layer], tf[~layer] + len(outer)])
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(tv.astype(np.float32)), o3d.core.Tensor(tf.astype(np.uint32))
    )
    return scene, np.arange(len(tf)) < layer.sum()


def viewed_truth(
    scene, is_hair: np.ndarray, points_mm: np.ndarray, normals: np.ndarray, video: Path
) -> np.ndarray:
    """(N,) the share of hair (0-1; NaN where no camera saw it) that the true
    cameras see at each point (N, 3) of the textured surface with its normal (N, 3),
    both in the truth frame (mm): from each of VIEWED_CAMERAS true cameras spread
    over the video that has the point in its frame (pinhole) and in front of its
    surface, the ray through the point meets the rendered truth (`rendered_truth`:
    scene and which faces are hair), weighed by the squared cosine of the viewing
    angle (a grazing view counts little; the texture's own weights also count
    distance and sharpness). A ray stopped more than VIEWED_OCCLUDED_MM before the
    point is something else in front (a nose, an ear). Where S_outer bridges a
    step of the hair (a bald patch, the hairline) it lies in the air, and the pixel
    shows what the cameras see through it, which the nearest face (`placed_truth`)
    does not say."""
    import open3d as o3d

    from headfit.recon.truth import read_truth

    q, n = points_mm, normals
    truth = read_truth(video / "truth")
    intr, frames = truth["intrinsics"], truth["frames"]
    K = np.asarray(intr["K"], np.float64)
    pick = np.unique(np.linspace(0, len(frames) - 1, VIEWED_CAMERAS).round().astype(int))
    vote, weight = np.zeros(len(q)), np.zeros(len(q))
    for i in pick:
        m = np.asarray(frames[i]["cam_from_world"], np.float64)
        R, t = m[:3, :3], m[:3, 3]
        centre = -R.T @ t
        d = q - centre
        dist = np.linalg.norm(d, axis=1)
        d /= dist[:, None]
        cos = -(n * d).sum(axis=1)
        pc = q @ R.T + t
        z = np.maximum(pc[:, 2], 1e-9)
        uv = pc[:, :2] / z[:, None] @ K[:2, :2].T + K[:2, 2]
        idx = np.flatnonzero(
            (cos > VIEWED_MIN_COS)
            & (pc[:, 2] > 0)
            & (uv[:, 0] >= 0)
            & (uv[:, 0] < intr["width"])
            & (uv[:, 1] >= 0)
            & (uv[:, 1] < intr["height"])
        )
        rays = np.concatenate([np.repeat(centre[None], len(idx), 0), d[idx]], axis=1)
        hit = scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))
        t_hit = hit["t_hit"].numpy()
        face = hit["primitive_ids"].numpy().astype(np.int64)
        vis = np.isfinite(t_hit) & (t_hit > dist[idx] - VIEWED_OCCLUDED_MM)
        j = idx[vis]
        w = cos[j] ** 2
        vote[j] += w * is_hair[face[vis]]
        weight[j] += w
    share = np.full(len(q), np.nan)
    seen = weight > 0
    share[seen] = vote[seen] / weight[seen]
    return share


def truth_shares(m: dict[str, np.ndarray]) -> dict[str, dict[str, float | None]]:
    """Per zone, the true hair's share of the map's decided, seen and whole area, from
    a `true_mask` record."""
    from headfit.texture import hairmap

    truth, area = m["truth"], m["area"]  # area: mm^2 per pixel on the surface textured
    cls = m["hair_class"]
    decided = (cls == hairmap.HAIR) | (cls == hairmap.SKIN)
    seen = cls != hairmap.UNSEEN

    def share(sel: np.ndarray, hair: np.ndarray = truth) -> float | None:
        w = area[sel].sum()
        return round(float(100 * area[sel & hair].sum() / w), 2) if w > 0 else None

    out = {}
    for i, name in enumerate(ZONES):
        z = m["zones"] == i
        out[name] = {
            "truth_decided_pct": share(z & decided),
            "truth_placed_decided_pct": share(z & decided, m["truth_placed"]),
            "truth_viewed_decided_pct": share(z & decided, m["truth_viewed"]),
            "truth_seen_pct": share(z & seen),
            # over the seen area, undecided included: what the decided share leaves out
            "truth_viewed_seen_pct": share(z & seen, m["truth_viewed"]),
            "truth_zone_pct": share(z),
            "decided_share": round(float(area[z & decided].sum() / max(area[z].sum(), 1e-9)), 4),
        }
    return out


def textured(folder: Path, session: int, synth_args: tuple[str, ...]) -> tuple[Path, Path, dict]:
    """A cached capture's reconstruction and fit (made once), its texture made
    again; (work, video, timing)."""
    work, video = reconstruct(folder, 1, session, synth_args)
    if not (work / "fit" / "S_outer.ply").is_file():
        fit_subject(work, video, [])
    t = run_timed(
        headfit(
            "texture",
            *paths(work, mesh="fit/S_outer.ply", skin_mesh="fit/S_final.ply"),
            *paths(work, poses="fit/poses.json", frames="frames", g_mesh="mesh/G.ply"),
            *paths(work, out_dir="texture"),
            "--threads",
            "2",
        )
    )
    return work, video, t


def case(cache: Path, name: str, synth_args: tuple[str, ...]) -> dict:
    work, video, t = textured(cache / f"hair_{name}", 1, synth_args)
    summary = json.loads((work / "texture" / "summary.json").read_text())
    measured = summary["scalp_zones"]["zones"]
    truth = truth_shares(true_mask(work, video))
    zones = {}
    for z, m in measured.items():
        tr = truth[z]
        judged = tr["decided_share"] >= MIN_DECIDED and m["hair_pct"] is not None
        zones[z] = {
            "hair_pct": m["hair_pct"],
            **tr,
            "seen_share": m["seen_share"],
            "undecided_share": m["undecided_share"],
            "error_points": round(m["hair_pct"] - tr["truth_decided_pct"], 2) if judged else None,
            "error_placed_points": round(m["hair_pct"] - tr["truth_placed_decided_pct"], 2)
            if judged
            else None,
            "error_viewed_points": round(m["hair_pct"] - tr["truth_viewed_decided_pct"], 2)
            if judged
            else None,
        }
    errs = [abs(v["error_points"]) for v in zones.values() if v["error_points"] is not None]
    judged = [v for v in zones.values() if v["error_points"] is not None]
    placed = [abs(v["error_placed_points"]) for v in judged]
    viewed = [abs(v["error_viewed_points"]) for v in judged]
    return {
        "max_error_viewed_points": round(max(viewed), 2) if viewed else None,
        "max_error_placed_points": round(max(placed), 2) if placed else None,
        "seconds": t["seconds"],
        "peak_mb": t["peak_mb"],
        "zones": zones,
        "max_error_points": round(max(errs), 2) if errs else None,
        "max_hair_pct": max((v["hair_pct"] or 0.0) for v in zones.values()),
    }


def visit_pair(cache: Path, name: str, synth_args: tuple[str, ...]) -> dict:
    """Session 1 of the short-haired subject against its session 2 (`synth_args`)."""
    w1, v1, _ = textured(cache / "visit_reference", 1, SHORT)
    w2, v2, _ = textured(cache / f"visit_{name}", 2, synth_args)
    out = cache / f"visits_{name}"
    args = []
    for w, label in ((w1, "s1"), (w2, "s2")):
        args += ["--texture", str(w / "texture"), "--mesh", str(w / "texture" / "surface.ply")]
        args += ["--metrics", str(w / "fit" / "metrics.json"), "--label", label]
    t = run_timed(headfit("compare", *args, "--out-dir", str(out / "compare")))
    measured = json.loads((out / "compare" / "summary.json").read_text())["visits"][0]
    # the truth over the same pixels: those both visits decided
    m1, m2 = true_mask(w1, v1), true_mask(w2, v2)
    decided = [np.isin(m["hair_class"], (1, 2)) for m in (m1, m2)]
    both = decided[0] & decided[1]
    area = m1["area"]
    t1, t2 = truth_shares(m1), truth_shares(m2)

    def change(sel: np.ndarray, key: str) -> float | None:
        w = area[sel].sum()
        if w <= 0:
            return None
        return round(float(100 * (area[sel & m2[key]].sum() - area[sel & m1[key]].sum()) / w), 2)

    zones = {}
    for z, m in measured["hair_by_zone"].items():
        sel = (m1["zones"] == ZONES.index(z)) & both
        true_change = change(sel, "truth")
        zones[z] = {
            **m,
            "true_change_points": true_change,
            "true_change_layer_points": change(sel, "truth_layer"),
            "true_change_placed_points": change(sel, "truth_placed"),
            "true_change_viewed_points": change(sel, "truth_viewed"),
            "true_zone_change_points": round(t2[z]["truth_zone_pct"] - t1[z]["truth_zone_pct"], 2),
            "error_points": None
            if true_change is None or m["change_points"] is None
            else round(m["change_points"] - true_change, 2),
        }
    s2 = json.loads((w2 / "texture" / "summary.json").read_text())["scalp_zones"]["skin"]
    return {
        "seconds": t["seconds"],
        "zones": zones,
        # each visit's own coverage against the viewed and the placed truth over its
        # decided area
        "visit_max_error_viewed_points": max(
            coverage_error(w, t, "truth_viewed_decided_pct") for w, t in ((w1, t1), (w2, t2))
        ),
        "visit_max_error_placed_points": max(
            coverage_error(w, t, "truth_placed_decided_pct") for w, t in ((w1, t1), (w2, t2))
        ),
        # the bald patches found in session 2 (on the textured surface) against the
        # true skin that lost its hair between the sessions (on the true skin head)
        "patches_found_mm2": s2.get("bald_patches", {}).get("area_mm2"),
        "true_thinned_mm2": thinned_area(v1, v2),
    }


def coverage_error(work: Path, truth: dict[str, dict], key: str) -> float:
    """The largest |measured - truth| over a video's zones (points; `key`: which
    truth of `truth_shares`), zones decided over at least MIN_DECIDED of their area."""
    zones = json.loads((work / "texture" / "summary.json").read_text())["scalp_zones"]["zones"]
    errs = [
        abs(m["hair_pct"] - truth[z][key])
        for z, m in zones.items()
        if m["hair_pct"] is not None and truth[z]["decided_share"] >= MIN_DECIDED
    ]
    return round(max(errs), 2) if errs else 0.0


def thinned_area(v1: Path, v2: Path) -> float:
    """mm^2 of the true skin of session 2 whose layer face is hair in session 1 and
    not in session 2."""
    from headfit.core.meshio import read_mesh

    skin, faces = read_mesh(v2 / "truth" / "mesh.ply")
    c1, c2 = (np.load(v / "truth" / "hair.npz")["covered"].astype(bool) for v in (v1, v2))
    lost = c1[faces].all(axis=1) & ~c2[faces].all(axis=1)
    e1, e2 = skin[faces[:, 1]] - skin[faces[:, 0]], skin[faces[:, 2]] - skin[faces[:, 0]]
    return round(float(0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)[lost].sum()), 1)


def change_error(zone: dict, key: str) -> float | None:
    """A zone's measured change in coverage less its true change `key` (points)."""
    if zone[key] is None or zone["change_points"] is None:
        return None
    return round(zone["change_points"] - zone[key], 2)


def table(rec: dict) -> dict:
    """The record's table: per style and zone, the measured coverage beside each truth."""
    return {
        "columns": [
            "style",
            "zone",
            "hair % (decided)",
            "truth, decided",
            "truth viewed, decided",
            "truth placed, decided",
            "truth viewed, seen",
            "truth, seen",
            "truth, zone",
            "seen",
            "undecided",
        ],
        "rows": [
            [
                style,
                zone,
                z["hair_pct"],
                z["truth_decided_pct"],
                z["truth_viewed_decided_pct"],
                z["truth_placed_decided_pct"],
                z["truth_viewed_seen_pct"],
                z["truth_seen_pct"],
                z["truth_zone_pct"],
                z["seen_share"],
                z["undecided_share"],
            ]
            for style in STYLES
            for zone, z in rec[style]["zones"].items()
        ],
    }


def main() -> None:
    p = parser(__doc__.splitlines()[0])
    args = p.parse_args()
    rec = run_cases(STYLES, lambda name, synth_args: case(args.cache, name, synth_args))
    rec["visits"] = run_cases(PAIRS, lambda n, synth_args: visit_pair(args.cache, n, synth_args))
    bald_ok = rec["bald"]["max_hair_pct"] <= 3.0
    haired = [rec[n]["max_error_points"] for n in STYLES if n != "bald"]
    rec["bald_max_hair_pct"] = rec["bald"]["max_hair_pct"]
    rec["haired_max_error_points"] = max(e for e in haired if e is not None)
    unchanged = rec["visits"]["unchanged"]["zones"]
    rec["unchanged_beyond_bound"] = [z for z, v in unchanged.items() if v["beyond_bound"]]
    rec["unchanged_patch_mm2"] = rec["visits"]["unchanged"]["patches_found_mm2"]
    rec["haired_max_error_placed_points"] = max(
        rec[n]["max_error_placed_points"] for n in STYLES if n != "bald"
    )
    rec["visits_max_error_placed_points"] = max(
        v["visit_max_error_placed_points"] for v in rec["visits"].values()
    )
    rec["haired_max_error_viewed_points"] = max(
        rec[n]["max_error_viewed_points"] for n in STYLES if n != "bald"
    )
    rec["visits_max_error_viewed_points"] = max(
        v["visit_max_error_viewed_points"] for v in rec["visits"].values()
    )
    changes_ok = True
    for pair, zones in CHANGED.items():
        for z in zones:
            v = rec["visits"][pair]["zones"][z]
            found = bool(v["beyond_bound"] and (v["change_points"] or 0) < 0)
            rec[f"{pair}_{z}_found"] = found
            rec[f"{pair}_{z}_error_viewed_points"] = change_error(v, "true_change_viewed_points")
            rec[f"{pair}_{z}_error_placed_points"] = change_error(v, "true_change_placed_points")
            rec[f"{pair}_{z}_error_points"] = v["error_points"]
            e = rec[f"{pair}_{z}_error_viewed_points"]
            changes_ok &= found and e is not None and abs(e) <= 5.0
    rec["thinned_patch_mm2"] = rec["visits"]["thinned_crown"]["patches_found_mm2"]
    rec["true_thinned_mm2"] = rec["visits"]["thinned_crown"]["true_thinned_mm2"]
    rec["meets_target"] = bool(
        bald_ok
        and rec["haired_max_error_viewed_points"] <= 5.0
        and rec["visits_max_error_viewed_points"] <= 5.0
        and not rec["unchanged_beyond_bound"]
        and changes_ok
    )
    rec["table"] = table(rec)
    write(args.out, "scalp", rec)


if __name__ == "__main__":
    main()
