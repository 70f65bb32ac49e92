"""`headfit compare`: scalp maps of one subject's visits, pixel by pixel.

Every scalp map shares one grid of model points (`scalpmap`), so visit k and the
reference visit (the first) compare directly where both saw the scalp. Before the
difference, visit k is brought to the reference's colour scale by one gain per
channel (the median ratio over the co-covered scalp): exposure and the room's
light differ between visits, the skin should not.

Both maps are smoothed first (`smooth_mm`, masked Gaussian): the fits register
the two heads to a few millimetres, so the skin's finer grain cannot be compared.
Each visit's de-lighting leaves its own broad residual (another room, another key
light); a smooth colour-ratio field between the visits (`flatten_mm`), fitted
without the pixels that differ locally, is divided out. This also removes real
changes broader than `flatten_mm`: the per-sector means before flattening
(`mean_abs_difference_unflattened_rgb`) keep those.

A change is a connected area of at least `min_area_mm2` where the luminance
difference exceeds `threshold_sigma` robust standard deviations of the whole
difference (and at least `min_threshold`), inside `scalp_top` (`changes_in`) and
where both visits saw the skin with a mean viewing cosine of at least
`min_view_cos` (the top of the head, seen only at grazing angles from an orbit at
head height, is compared but raises no change). Each change is reported with its
area, mean difference and centroid on each visit's textured surface S_outer (model
mm; the skin head S_final where there is no hair).

The registration residual bounds what a difference can mean: each visit's S_outer
is registered to its own G to within its scalp distance (`hair_layer` ->
`chamfer_G_surface_mm` in metrics.json; S_final's in a record without one); the
two together, sqrt(r_ref^2 + r_k^2), are how far one map
pixel may sit from the same skin in the other visit, and that distance times the
reference's colour gradient is the difference misregistration alone can make.
Beyond `max_registration_mm` the comparison is flagged unreliable.

Hair per zone: where both visits' texture stages made a hair map, `hair_by_zone`
gives each zone's hair coverage in both visits over the area both decided (the
same patch of scalp: a visit's own figure also moves with what it happened to
see), its change (points) and the bound from the two visits' own noise
(`headfit.evaluate.coverage`), and `hair_change_{visit}.png` maps hair lost and
gained where both visits decided.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from headfit.core import atomic
from headfit.core.errors import ConfigError, InputError
from headfit.core.log import get_logger
from headfit.core.meshio import read_mesh
from headfit.evaluate.coverage import coverage_change
from headfit.models.model import load_model
from headfit.models.zones import ZONES
from headfit.texture import hairmap, scalpmap

log = get_logger()
SCHEMA_VERSION = 1
LUMA = np.array([0.299, 0.587, 0.114])


@dataclass(frozen=True)
class CompareConfig:
    threshold_sigma: float = 5.0
    min_threshold: float = 12.0  # 8-bit levels of luminance
    min_area_mm2: float = 10.0
    smooth_mm: float = 2.0  # compare at the scale registration supports (Gaussian sigma)
    min_view_cos: float = 0.3  # changes only where both visits saw the skin this squarely
    changes_in: str = "scalp_top"  # or "all": where changes are looked for
    max_registration_mm: float = 5.0  # beyond: the comparison is flagged unreliable
    flatten_mm: float = 30.0  # remove colour-ratio trends wider than this (0: keep)

    def __post_init__(self) -> None:
        if (
            self.threshold_sigma <= 0
            or self.min_threshold < 0
            or self.min_area_mm2 < 0
            or self.smooth_mm < 0
            or self.flatten_mm < 0
        ):
            raise ConfigError("compare: thresholds must be positive")
        if self.changes_in not in ("scalp_top", "all"):
            raise ConfigError(
                f"compare: changes_in must be scalp_top or all, not {self.changes_in!r}"
            )


def sectors(rho_deg: np.ndarray, max_deg: float) -> dict[str, np.ndarray]:
    """Named parts of the map: the vertex (within 30 degrees of it), then the
    frontal, left, right and occipital quarters (face at the bottom, +x right)."""
    S = rho_deg.shape[0]
    c = (np.arange(S) + 0.5) / S * 2 - 1
    x, z = np.meshgrid(c, c)
    phi = np.degrees(np.arctan2(x, z))  # 0: towards the face
    vertex = rho_deg <= 30
    out = {"vertex": vertex}
    out["frontal"] = ~vertex & (np.abs(phi) <= 45)
    out["occipital"] = ~vertex & (np.abs(phi) >= 135)
    out["right_x"] = ~vertex & (phi > 45) & (phi < 135)
    out["left_x"] = ~vertex & (phi < -45) & (phi > -135)
    return out


def pixel_area_mm2(points: np.ndarray) -> np.ndarray:
    """(S, S) surface area of each map pixel from the pixel positions (S, S, 3)."""
    dx = np.gradient(points, axis=1)
    dy = np.gradient(points, axis=0)
    a = np.linalg.norm(np.cross(dx, dy), axis=-1)
    return np.nan_to_num(a, nan=0.0)


def smooth(image: np.ndarray, valid: np.ndarray, sigma_px: float) -> np.ndarray:
    """Gaussian blur of `image` (S, S, C) over the `valid` pixels only
    (normalised convolution: no colour bleeds in from unseen pixels)."""
    if sigma_px <= 0:
        return image
    m = valid.astype(np.float64)
    num = cv2.GaussianBlur(image * m[..., None], (0, 0), sigma_px)
    den = cv2.GaussianBlur(m, (0, 0), sigma_px)
    return num / np.maximum(den, 1e-6)[..., None]


def _residual_mm(metrics: Path | str | None) -> float | None:
    """The textured surface's registration to G: S_outer's scalp distance, or
    S_final's in a record without a hair layer."""
    if metrics is None:
        return None
    m = atomic.read_json(metrics)
    try:
        layer = m.get("hair_layer") or {}
        if "chamfer_G_surface_mm" in layer:
            return float(layer["chamfer_G_surface_mm"])
        return float(m["meshes"]["S_final"]["chamfer_G_surface_mm"])
    except (KeyError, TypeError, AttributeError) as exc:
        raise InputError(metrics, "no S_outer or S_final chamfer_G_surface_mm") from exc


def diff_image(diff: np.ndarray, valid: np.ndarray, scale: float = 40.0) -> np.ndarray:
    """RGB uint8: luminance difference from blue (darker) through white to red
    (brighter), +-`scale` levels at full colour; grey where not compared."""
    t = np.clip(diff / scale, -1, 1)
    img = np.ones(diff.shape + (3,))
    img[..., 0] -= np.clip(-t, 0, 1)  # less red where darker
    img[..., 1] -= np.abs(t)
    img[..., 2] -= np.clip(t, 0, 1)
    img[~valid] = 0.35
    return np.clip(img * 255 + 0.5, 0, 255).astype(np.uint8)


def co_decided_change(
    ref: dict[str, Any], cur: dict[str, Any], area: np.ndarray
) -> dict[str, dict[str, Any]]:
    """Per zone, both visits' hair coverage over the area both decided (hair or skin
    in both: the same patch of scalp, whatever else each visit saw), its change and
    the bound (`headfit.evaluate.coverage`), with each visit's seen share."""
    H, K = hairmap.HAIR, hairmap.SKIN
    a, b = ref["hair_class"], cur["hair_class"]
    both = np.isin(a, (H, K)) & np.isin(b, (H, K))

    def zone_record(cls: np.ndarray, z: np.ndarray) -> dict[str, float | None]:
        dec = float(area[z & both].sum())
        seen = float(area[z & (cls != hairmap.UNSEEN)].sum())
        total = float(area[z].sum())
        return {
            "hair_pct": round(100.0 * float(area[z & both & (cls == H)].sum()) / dec, 2)
            if dec
            else None,
            "decided_mm2": round(dec, 1),
            "seen_share": round(seen / total, 4) if total else None,
        }

    zones = ref["zones"]
    out = {}
    for i, name in enumerate(ZONES):
        z = zones == i
        ra, rb = {name: zone_record(a, z)}, {name: zone_record(b, z)}
        rec = coverage_change(ra, rb)[name]
        rec["both_decided_mm2"] = ra[name]["decided_mm2"]
        out[name] = rec
    return out


def hair_change_image(ref: dict[str, Any], cur: dict[str, Any]) -> np.ndarray:
    """(S, S, 3) uint8: where both visits decided, hair lost (red), hair gained
    (green), hair kept (brown) and skin kept (beige); hatched where either did not
    decide; the zones drawn in."""
    a, b = ref["hair_class"], cur["hair_class"]
    H, K = hairmap.HAIR, hairmap.SKIN
    both = np.isin(a, (H, K)) & np.isin(b, (H, K))
    img = scalpmap.unseen_pattern(a.shape)
    img[~ref["on_head"]] = 1.0
    for (x, y), rgb in {
        (H, K): (0.85, 0.15, 0.15),
        (K, H): (0.15, 0.65, 0.2),
        (H, H): (0.35, 0.25, 0.15),
        (K, K): (0.93, 0.82, 0.7),
    }.items():
        img[both & (a == x) & (b == y)] = rgb
    img = scalpmap.zone_overlay(img, ref["zones"], ref["on_head"])
    return np.clip(img * 255 + 0.5, 0, 255).astype(np.uint8)


SUBJECT_TEMPLATE = Path(__file__).parents[1] / "data" / "subject.html.j2"
PAGE_SIDE = 300  # px: each map on the subject's page


def _jpeg_data(img_rgb_u8: np.ndarray, side: int = PAGE_SIDE) -> str:
    import base64

    f = side / max(img_rgb_u8.shape[:2])
    small = cv2.resize(img_rgb_u8, None, fx=f, fy=f, interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", small[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, 88])
    return "data:image/jpeg;base64," + base64.b64encode(buf.tobytes()).decode()


def subject_page(
    subject: str,
    texture_dirs: list[Path | str],
    labels: list[str],
    visits: list[dict[str, Any]],
    change_images: dict[str, np.ndarray],
) -> str:
    """The subject's page: each visit's scalp map and hair map side by side, and per
    later visit the hair change map and the per-zone change table."""
    import jinja2

    def png(path: Path) -> str | None:
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        return None if img is None else _jpeg_data(img[..., ::-1])

    def pct(x: Any) -> str:
        return "-" if x is None else f"{x:.0f}%"

    def zone_row(z: dict[str, Any]) -> dict[str, Any]:
        ch, bound = z["change_points"], z["bound_points"]
        return {
            "reference": pct(z["reference_pct"]),
            "visit": pct(z["visit_pct"]),
            "change": "-" if ch is None else f"{ch:+.1f}",
            "bound": "-" if bound is None else f"±{bound:.1f}",
            "beyond": z["beyond_bound"],
            "alike": "yes" if z["seen_alike"] else "no",
        }

    shown = [
        {
            "label": lab,
            "map": png(Path(d) / "scalp_map.png"),
            "hair": png(Path(d) / "scalp_hair.png"),
        }
        for d, lab in zip(texture_dirs, labels, strict=True)
    ]
    changes = []
    for rec in visits:
        zones = rec.get("hair_by_zone") or {}
        img = change_images.get(rec["visit"])
        changes.append(
            {
                "label": rec["visit"],
                "image": None if img is None else _jpeg_data(img),
                "reliable": rec["reliable"],
                "registration": rec["registration_residual_mm"],
                "zones": [  # front to back
                    (n.replace("_", " "), zone_row(zones[n])) for n in ZONES if n in zones
                ],
            }
        )
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(SUBJECT_TEMPLATE.parent),
        autoescape=True,
        keep_trailing_newline=True,
    )
    return env.get_template(SUBJECT_TEMPLATE.name).render(
        subject=subject, reference=labels[0], visits=shown, changes=changes
    )


def run(
    texture_dirs: list[Path | str],
    meshes: list[Path | str],
    labels: list[str],
    out_dir: Path | str,
    metrics: list[Path | str] | None = None,
    cfg: CompareConfig = CompareConfig(),
    subject: str = "",
    page: Path | str | None = None,
) -> dict[str, Any]:
    """Compare visits 2.. with visit 1 (the reference); writes `out_dir`, and the
    subject's page (`subject_page`) to `page` (default: `out_dir/index.html`)."""
    from headfit.core.images import write_png

    if len(texture_dirs) < 2:
        raise InputError(texture_dirs[0] if texture_dirs else out_dir, "need two or more visits")
    if not (len(texture_dirs) == len(meshes) == len(labels)):
        raise InputError(out_dir, "one mesh and one label per visit")
    maps = [scalpmap.load(d) for d in texture_dirs]
    summaries = [atomic.read_json(Path(d) / "summary.json") for d in texture_dirs]
    model_spec = summaries[0]["config"]["model"]
    size = maps[0]["image"].shape[0]
    max_deg = float(maps[0]["max_deg"])
    for d, m, s in zip(texture_dirs, maps, summaries, strict=True):
        if m["image"].shape[0] != size or float(m["max_deg"]) != max_deg:
            raise InputError(d, "scalp map grid differs from the first visit's")
        if s["config"]["model"] != model_spec:
            raise InputError(d, f"texture of another model ({s['config']['model']!r})")
    model = load_model(model_spec)
    grid = scalpmap.map_grid(model, size, max_deg)
    region = grid["region"]
    parts = sectors(grid["rho_deg"], max_deg)
    residuals = [_residual_mm(m) for m in metrics] if metrics else [None] * len(meshes)
    pts = []
    for mesh in meshes:
        v, f = read_mesh(mesh)
        if len(v) != model.n_vertices:
            raise InputError(mesh, f"not a mesh of model {model.name!r}'s topology")
        pts.append(scalpmap.points(grid, v, f))
    area = pixel_area_mm2(pts[0])
    on_head = grid["face"] >= 0
    px_mm = float(np.sqrt(np.median(area[on_head & (area > 0)])))
    sigma_px = cfg.smooth_mm / px_mm
    ref = smooth(maps[0]["image"].astype(np.float64) * 255.0, maps[0]["seen"], sigma_px)
    ref_l = ref @ LUMA
    gy, gx = np.gradient(ref_l)
    step_mm = np.sqrt(np.maximum(area, 1e-9))
    grad = np.hypot(gx, gy) / step_mm  # levels per mm
    visits = []
    images = {}
    for k in range(1, len(maps)):
        cur = smooth(maps[k]["image"].astype(np.float64) * 255.0, maps[k]["seen"], sigma_px)
        valid = maps[0]["seen"] & maps[k]["seen"] & on_head
        if valid.sum() < 100:
            raise InputError(texture_dirs[k], "too little scalp seen in both visits to compare")
        gain = np.median(ref[valid], axis=0) / np.maximum(np.median(cur[valid], axis=0), 1e-6)
        cur = cur * gain
        raw_diff = cur - ref
        field = np.ones_like(cur)
        keep = valid.copy()
        for _ in range(3 if cfg.flatten_mm > 0 else 0):
            # Each visit's de-lighting leaves its own broad residual (another room,
            # another key light): a smooth colour-ratio field between the visits,
            # fitted without the pixels that differ locally, is divided out.
            ratio = np.where(keep[..., None], ref / np.maximum(cur, 1.0), 1.0)
            field = smooth(ratio, keep, cfg.flatten_mm / px_mm)
            d_l = (cur * field - ref) @ LUMA
            mad = 1.4826 * np.median(np.abs(d_l[valid] - np.median(d_l[valid])))
            keep = valid & (np.abs(d_l) <= max(cfg.threshold_sigma * mad, cfg.min_threshold))
        cur = cur * field
        diff = cur - ref
        diff_l = diff @ LUMA
        med = np.median(diff_l[valid])
        sigma = 1.4826 * np.median(np.abs(diff_l[valid] - med))
        thr = max(cfg.threshold_sigma * sigma, cfg.min_threshold)
        # skin seen only at grazing angles in either visit (the top of the head in
        # an orbit at head height) is compared but cannot raise a change
        sure = (
            valid
            & (maps[0]["view_cos"] >= cfg.min_view_cos)
            & (maps[k]["view_cos"] >= cfg.min_view_cos)
        )
        if cfg.changes_in == "scalp_top":
            sure &= region
        changed = (np.abs(diff_l) > thr) & sure
        changed = cv2.morphologyEx(
            changed.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)
        )
        n, lab = cv2.connectedComponents(changed, connectivity=8)
        changes = []
        for c in range(1, n):
            sel = lab == c
            a = float(area[sel].sum())
            if a < cfg.min_area_mm2:
                continue
            w = area[sel] / max(a, 1e-12)
            centroids = {
                labels[j]: np.round((pts[j][sel] * w[:, None]).sum(0), 3).tolist() for j in (0, k)
            }
            rr, cc = np.nonzero(sel)
            changes.append(
                {
                    "area_mm2": round(a, 2),
                    "mean_difference_rgb": np.round(diff[sel].mean(0), 2).tolist(),
                    "mean_difference_luma": round(float(diff_l[sel].mean()), 2),
                    "centroid_mm": centroids,
                    "map_pixel": [round(float(cc.mean()), 1), round(float(rr.mean()), 1)],
                }
            )
        changes.sort(key=lambda c: -c["area_mm2"])
        by_sector = {}
        for name, mask in {"all": on_head, "scalp_top": region, **parts}.items():
            m = valid & mask
            if m.sum() == 0:
                continue
            by_sector[name] = {
                "pixels": int(m.sum()),
                "mean_difference_rgb": np.round(diff[m].mean(0), 3).tolist(),
                "mean_abs_difference_rgb": np.round(np.abs(diff[m]).mean(0), 3).tolist(),
                "p95_abs_difference_luma": round(float(np.percentile(np.abs(diff_l[m]), 95)), 3),
                "changed_fraction": round(float(changed[m].mean()), 5),
            }
        rr = [r for r in (residuals[0], residuals[k]) if r is not None]
        reg_mm = float(np.sqrt(sum(r * r for r in rr))) if len(rr) == 2 else None
        reliable = reg_mm is None or reg_mm <= cfg.max_registration_mm
        if not reliable:
            log.warning(
                "compare %s vs %s: registration residual %.1f mm > %.1f mm: the heads are "
                "not registered well enough for their differences to mean a change",
                labels[k],
                labels[0],
                reg_mm,
                cfg.max_registration_mm,
            )
        rec = {
            "visit": labels[k],
            "reference": labels[0],
            "gain_rgb": np.round(gain, 4).tolist(),
            "compared_fraction": round(float(valid.sum() / max(on_head.sum(), 1)), 4),
            "change_eligible_fraction": round(float(sure.sum() / max(on_head.sum(), 1)), 4),
            "pixel_mm": round(px_mm, 4),
            "mean_abs_difference_rgb": np.round(np.abs(diff[valid]).mean(0), 3).tolist(),
            "mean_abs_difference_unflattened_rgb": np.round(
                np.abs(raw_diff[valid]).mean(0), 3
            ).tolist(),
            "mean_difference_rgb": np.round(diff[valid].mean(0), 3).tolist(),
            "noise_sigma_luma": round(float(sigma), 3),
            "threshold_luma": round(float(thr), 3),
            "by_sector": by_sector,
            "changes": changes,
            "registration_residual_mm": None if reg_mm is None else round(reg_mm, 3),
            "reliable": reliable,
            "misregistration_difference_luma": None
            if reg_mm is None
            else round(float(np.median(grad[valid]) * reg_mm), 3),
        }
        if "hair_class" in maps[0] and "hair_class" in maps[k]:
            rec["hair_by_zone"] = co_decided_change(maps[0], maps[k], area)
        visits.append(rec)
        images[labels[k]] = (cur, diff_l, diff, valid, changed)
        log.info(
            "compare %s vs %s: mean |diff| %s, %d change(s)",
            labels[k],
            labels[0],
            rec["mean_abs_difference_rgb"],
            len(changes),
        )
    summary = {
        "schema_version": SCHEMA_VERSION,
        "config": asdict(cfg),
        "units": "8-bit levels (0-255); centroids in each visit's model space, mm",
        "reference": labels[0],
        "visits": visits,
    }
    change_images: dict[str, np.ndarray] = {}
    with atomic.atomic_dir(out_dir) as tmp:
        ref_u8 = np.clip(ref + 0.5, 0, 255).astype(np.uint8)
        for label, (cur, diff_l, diff_rgb, valid, changed) in images.items():
            d = diff_image(diff_l, valid)
            write_png(tmp / f"diff_{label}.png", d)
            cur_u8 = np.clip(cur + 0.5, 0, 255).astype(np.uint8)
            # outline the changes on the difference panel
            edge = cv2.morphologyEx(changed, cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8)) > 0
            d[edge] = (0, 160, 0)
            strip = np.hstack([ref_u8, cur_u8, d])
            write_png(tmp / f"compare_{label}.png", strip)
            k = labels.index(label)
            if "hair_class" in maps[0] and "hair_class" in maps[k]:
                change = hair_change_image(maps[0], maps[k])
                change_images[label] = change
                write_png(tmp / f"hair_change_{label}.png", change)
            np.savez_compressed(
                tmp / f"diff_{label}.npz",
                diff_luma=diff_l.astype(np.float32),
                diff_rgb=diff_rgb.astype(np.float32),
                valid=valid,
            )
        atomic.write_json(tmp / "summary.json", summary)
        html = subject_page(
            subject or Path(out_dir).parent.name, texture_dirs, labels, visits, change_images
        )
        if page is None:
            (tmp / "index.html").write_text(html)
    if page is not None:
        with atomic.atomic_file(page, ".html") as tmp_page:
            tmp_page.write_text(html)
    return summary
