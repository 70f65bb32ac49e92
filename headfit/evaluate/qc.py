"""`headfit qc`: a verdict for one video, `ok`, `check` or `failed`, with its reasons.

The verdict judges figures that the stages already wrote (`sfm/summary.json`,
`fit/stage1.json`, `fit/stage2.json`, `fit/faces.json`, `eval/metrics.json`) and a
few measured here from the stage outputs:

- `azimuth_coverage_deg`: how much of the circle around the head's up axis (the
  fitted model's +y) the registered cameras cover, 360 minus the widest empty gap;
  stage 2 needs views all around.
- `g_coverage`: the share of S_final's scalp and face vertices within
  `g_coverage_mm` of G (point to surface, mm at head width 160 mm): a G that is a
  fragment of the head leaves most of S_final far from it.
- `g_scale`: the median, over S_final's face vertices, of G's distance from
  S_final's centre along the ray through the vertex over the vertex's own
  distance. A head fitted at the wrong size sits inside or outside G everywhere,
  which this names directly; a partial G still measures the part it has. The face
  only: over the scalp S_final is the skin head, and G is the hair where there is
  hair. `outer_g_scale` is the same figure for the hair layer S_outer over its
  scalp and face, where G is what the cameras saw.
- `face_to_G_mm`: the mean distance from S_final's face vertices to G: a face
  fitted off G, or hair over the face (a fringe, a beard), lies far from it.
- `outer_chamfer_G_mm`: S_outer's scalp to G (the evaluation's Chamfer), S_final's
  own (`chamfer_G_mm`, Table 3's figure) where there is no hair layer record.
- `hair_thickness_mean_mm` and `hair_spike_share`: the hair layer's mean thickness
  over the scalp and the share of its scalp vertices whose offset was cut back as a
  spike (stage 2's record): a layer far thicker than hair, or made of spikes, is
  not the head's outer surface.
- `crown_seen_share`: the share of the crown (the top of the head within 30 degrees
  of its vertex) that at least two registered frames see within 45 degrees of its
  normal (`headfit.evaluate.crown`): an orbit at eye level films it edge on, and
  the scalp map then has nothing to show there.
- `sitter_motion_mm` and `sitter_turn_deg`: how far the sitter's head moved relative
  to the room during the capture, the 95th percentile of its centre's shift from
  its mean position (mm, through the fit's scale) and of its turn (degrees), from
  the SfM stage's two models (`sfm/summary.json` -> `head_frame`). The cameras are
  the head's, so a sway of a few mm costs nothing; more is a sitter who changed
  posture, which a rigid head cannot follow.
- `sharpness`: the median over frames of the Laplacian's standard deviation on the
  frame shrunk to 640 px (grey levels); `badly_exposed_share`: frames whose mean
  grey level is below 30 or above 225, or with a fifth of their pixels clipped.

Each figure has a bound for `check` and, where a value says the head is wrong,
one for `failed` (`QcConfig`; the defaults and the distributions they come from are
in docs/qc.md). A figure that a stage output lacks (an older results folder) gives
`check` naming the missing figure, never `ok`.

Frames: S_final (as the fit wrote it, `fit/S_final_sfm.ply`) and G in SfM space;
distances in mm after the evaluation's normalisation (S_final's head breadth = 160
mm). A model other than the one stage 2 recorded is refused.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from headfit.core import atomic
from headfit.core.errors import ConfigError, InputError
from headfit.core.log import get_logger

log = get_logger()
SCHEMA_VERSION = 1
VERDICTS = ("ok", "check", "failed")
INCLUDE = ("ok", "check", "all")


@dataclass(frozen=True)
class QcConfig:
    """Bounds of the verdict (see docs/qc.md for the measured distributions)."""

    include: str = "ok"  # which verdicts the paper's tables average over: ok, check or all
    min_registered_fraction: float = 0.8  # check below
    max_reprojection_px: float = 2.0  # check above
    min_azimuth_coverage_deg: float = 240.0  # check below
    fail_azimuth_coverage_deg: float = 120.0  # failed below
    max_face_disagreement: float = 0.34  # check above: share of fit frames on another face
    max_stage1_rms_iod: float = 0.08  # check above (stage 1 stops above fit.max_landmark_rms_iod)
    max_stage2_rms_iod: float = 0.06  # check above
    fail_stage2_rms_iod: float = 0.15  # failed above
    g_coverage_mm: float = 10.0  # a vertex within this of G counts as covered
    min_g_coverage: float = 0.7  # check below
    fail_g_coverage: float = 0.4  # failed below
    max_g_scale_error: float = 0.06  # check when |g_scale - 1| is above
    fail_g_scale_error: float = 0.15  # failed above
    max_chamfer_g_mm: float = 8.0  # check above: S_outer's scalp to G
    fail_chamfer_g_mm: float = 20.0  # failed above
    max_face_to_g_mm: float = 5.0  # check above: S_final's face to G
    max_hair_mean_mm: float = 40.0  # check above: the hair layer's mean thickness
    max_hair_spike_share: float = 0.15  # check above: its scalp vertices cut as spikes
    min_scalp_features: int = 20  # check below
    min_crown_seen: float = 0.5  # check below: the crown's share seen from above
    max_sitter_motion_mm: float = 10.0  # check above: the head's shift in the room (p95)
    fail_sitter_motion_mm: float = 40.0  # failed above
    min_sharpness: float = 4.0  # check below
    max_badly_exposed_share: float = 0.25  # check above

    def __post_init__(self) -> None:
        if self.include not in INCLUDE:
            raise ConfigError(f"qc.include={self.include!r}: one of {', '.join(INCLUDE)}")
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name != "include" and (not isinstance(v, (int, float)) or v < 0):
                raise ConfigError(f"qc.{f.name}={v!r}: a number at least 0")
        for a, b in (
            ("fail_azimuth_coverage_deg", "min_azimuth_coverage_deg"),
            ("fail_g_coverage", "min_g_coverage"),
        ):
            if getattr(self, a) > getattr(self, b):
                raise ConfigError(f"qc.{a} must be at most qc.{b}")
        for a, b in (
            ("max_stage2_rms_iod", "fail_stage2_rms_iod"),
            ("max_g_scale_error", "fail_g_scale_error"),
            ("max_chamfer_g_mm", "fail_chamfer_g_mm"),
            ("max_sitter_motion_mm", "fail_sitter_motion_mm"),
        ):
            if getattr(self, a) > getattr(self, b):
                raise ConfigError(f"qc.{a} must be at most qc.{b}")
        for name in (
            "min_registered_fraction",
            "max_face_disagreement",
            "min_g_coverage",
            "min_crown_seen",
        ):
            if getattr(self, name) > 1:
                raise ConfigError(f"qc.{name}={getattr(self, name)}: a share, at most 1")


# -- figures measured here ------------------------------------------------------------------
def azimuth_coverage_deg(centres: np.ndarray, head_centre: np.ndarray, up: np.ndarray) -> float:
    """360 minus the widest gap between the cameras' azimuths around `up` through
    `head_centre` (all SfM space)."""
    up = up / np.linalg.norm(up)
    d = centres - head_centre
    d = d - np.outer(d @ up, up)
    a = np.cross(up, [1.0, 0.0, 0.0])
    if np.linalg.norm(a) < 1e-6:
        a = np.cross(up, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(up, a)
    az = np.sort(np.degrees(np.arctan2(d @ b, d @ a)) % 360.0)
    if len(az) < 2:
        return 0.0
    gaps = np.diff(np.concatenate([az, [az[0] + 360.0]]))
    return float(360.0 - gaps.max())


def g_coverage(points_mm: np.ndarray, g_vertices_mm: np.ndarray, g_faces, within_mm: float):
    """Share of points (N, 3) within `within_mm` of G's surface (both in mm)."""
    from headfit.evaluate.distances import point_to_surface

    d = point_to_surface(points_mm, g_vertices_mm, g_faces)
    return float((d <= within_mm).mean())


def g_scale(
    points: np.ndarray, centre: np.ndarray, g_vertices: np.ndarray, g_faces
) -> float | None:
    """The median over points (N, 3) of G's distance from `centre` along the ray
    through the point, over the point's own distance (one frame): 1 where S_final
    has G's size. Rays that miss G, or meet it beyond twice or within half the
    point's distance (another surface), do not count, so a partial G still
    measures the part it has."""
    from headfit.core.render import make_scene

    scene = make_scene(g_vertices, g_faces, threads=1)
    d = points - centre
    r = np.linalg.norm(d, axis=1)
    rays = np.concatenate([np.broadcast_to(centre, d.shape), d / r[:, None]], axis=1)
    t = scene.cast(rays)["t_hit"]
    ratio = t / r
    ratio = ratio[np.isfinite(ratio) & (ratio > 0.5) & (ratio < 2.0)]
    return float(np.median(ratio)) if len(ratio) >= 20 else None


def frame_quality(frames_dir: Path, names: list[str], max_side: int = 640) -> dict[str, float]:
    """Median sharpness (std of the Laplacian, grey levels, frame shrunk to
    `max_side`) and the share of badly exposed frames, over up to 60 frames."""
    import cv2

    step = max(1, len(names) // 60)
    sharp, bad = [], 0
    used = names[::step]
    for n in used:
        img = cv2.imread(str(frames_dir / n), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise InputError(frames_dir / n, "frame unreadable")
        f = max_side / max(img.shape)
        if f < 1:
            img = cv2.resize(img, None, fx=f, fy=f, interpolation=cv2.INTER_AREA)
        sharp.append(float(cv2.Laplacian(img, cv2.CV_32F).std()))
        mean = float(img.mean())
        clipped = float(((img <= 2) | (img >= 253)).mean())
        bad += mean < 30 or mean > 225 or clipped > 0.2
    return {"sharpness": float(np.median(sharp)), "badly_exposed_share": bad / len(used)}


# -- the verdict ----------------------------------------------------------------------------
def _read(path: Path) -> dict[str, Any] | None:
    return atomic.read_json(path) if path.is_file() else None


def _median_iod(faces: dict[str, Any], names: list[str]) -> float | None:
    by_name = {r["file"]: r for r in faces.get("frames", [])}
    iods = []
    for n in names:
        face = by_name.get(n, {}).get("face")
        if face:
            p = np.asarray(face["points"], float)
            iods.append(float(np.linalg.norm(p[36] - p[45])))
    return float(np.median(iods)) if iods else None


def measure(video_dir: Path | str, model_spec: str = "open", cfg: QcConfig | None = None):
    """Every figure of the verdict for one video's results folder: name -> value
    (None where a stage output lacks it), and name -> the file it came from."""
    from headfit.core.cameras import load_cameras
    from headfit.core.meshio import read_mesh
    from headfit.evaluate.evaluation import check_model, fitted_mesh
    from headfit.fit.records import sim_from_record
    from headfit.models.model import load_model

    cfg = cfg or QcConfig()
    d = Path(video_dir)
    figures: dict[str, Any] = {}
    source: dict[str, str] = {}

    def put(name: str, value: Any, src: str) -> None:
        figures[name] = value
        source[name] = src

    sfm = _read(d / "sfm" / "summary.json") or {}
    put("registered_fraction", sfm.get("registered_fraction"), "sfm/summary.json")
    put("reprojection_error_px", sfm.get("reprojection_error_px"), "sfm/summary.json")
    stage1 = _read(d / "fit" / "stage1.json")
    stage2 = _read(d / "fit" / "stage2.json")
    faces = _read(d / "fit" / "faces.json")
    metrics = _read(d / "eval" / "metrics.json")
    meta = _read(d / "frames.json")
    lm = _read(d / "landmarks.json")
    if stage1 is not None:
        put("stage1_rms_iod", stage1.get("landmarks_rms_iod"), "fit/stage1.json")
    else:
        put("stage1_rms_iod", None, "fit/stage1.json")
    if stage1 is not None and faces is not None and lm is not None and lm.get("fit"):
        # the landmark stage's fit frames whose face the subject check found to be
        # another face, or that stage 1 dropped as disagreeing with the others
        fit = set(lm["fit"])
        other = {
            r["file"]
            for r in (faces.get("consensus") or {}).get("rejected", [])
            if r.get("reason") in ("another face", "agree with no face")
        }
        # frames dropped only by the consensus's tighter bounds are the subject's
        # face with worse points, not another face
        loose = float((stage1.get("config") or {}).get("max_frame_rms_iod", 0.0))
        other |= {
            r["file"]
            for r in stage1.get("dropped_frames", [])
            if r.get("rms_iod") is None or r["rms_iod"] > loose
        }
        put(
            "face_disagreement",
            round(len(other & fit) / len(fit), 4),
            "landmarks.json, fit/faces.json, fit/stage1.json",
        )
    else:
        put("face_disagreement", None, "landmarks.json, fit/faces.json, fit/stage1.json")
    if stage2 is not None and stage2.get("residuals") and faces is not None and stage1:
        iod = _median_iod(faces, list(stage1.get("frames", [])))
        rows = stage2["residuals"]
        # the iterate stage 2 kept (older records: the last)
        lm_px = rows[min(int(stage2.get("chosen_iteration", len(rows) - 1)), len(rows) - 1)].get(
            "landmarks_rms_px"
        )
        put(
            "stage2_rms_iod",
            round(lm_px / iod, 4) if iod and lm_px is not None else None,
            "fit/stage2.json, fit/faces.json",
        )
    else:
        put("stage2_rms_iod", None, "fit/stage2.json")
    put(
        "scalp_features",
        stage2.get("n_scalp_features") if stage2 else None,
        "fit/stage2.json",
    )
    chamfer = None
    norm = None
    if metrics is not None:
        chamfer = (metrics.get("meshes", {}).get("S_final") or {}).get("chamfer_G_mm")
        norm = (metrics.get("normalisation") or {}).get("sfm_to_mm")
    put("chamfer_G_mm", chamfer, "eval/metrics.json")
    layer_m = (metrics or {}).get("hair_layer") or {}
    outer_chamfer = layer_m.get("chamfer_G_mm", chamfer if metrics is not None else None)
    put("outer_chamfer_G_mm", outer_chamfer, "eval/metrics.json")
    layer = (stage2 or {}).get("hair_layer") or {}
    if stage2 is not None and layer.get("layer"):
        put("hair_thickness_mean_mm", layer.get("thickness_mean_mm"), "fit/stage2.json")
        n = layer.get("scalp_vertices") or 0
        share = round(layer.get("spikes_cut", 0) / n, 4) if n else None
        put("hair_spike_share", share, "fit/stage2.json")
    elif stage2 is not None and "hair_layer" in stage2:
        pass  # no layer (G without a scalp, its record says so): g_coverage judges that
    else:
        put("hair_thickness_mean_mm", None, "fit/stage2.json")
        put("hair_spike_share", None, "fit/stage2.json")
    g_path = d / "mesh" / "G.ply"
    views = load_cameras(d / "sfm") if (d / "sfm").is_dir() else {}
    if stage2 is not None and g_path.is_file() and norm:
        model = load_model(model_spec)
        T = sim_from_record(stage2["T"])
        check_model(d / "fit", stage2, model)
        verts = fitted_mesh(d / "fit", "S_final_sfm", model)  # SfM space, as the fit wrote it
        gv, gf = read_mesh(g_path)
        centre = verts.mean(axis=0)
        scalp = model.regions["scalp_top"]
        face = model.regions["face"]
        head = scalp | face
        put(
            "g_coverage",
            round(g_coverage(verts[head] * norm, gv * norm, gf, cfg.g_coverage_mm), 4),
            "mesh/G.ply, fit/stage2.json",
        )
        gs = g_scale(verts[face], centre, gv, gf)
        put("g_scale", None if gs is None else round(gs, 4), "mesh/G.ply, fit/stage2.json")
        from headfit.evaluate.distances import point_to_surface

        put(
            "face_to_G_mm",
            round(float(point_to_surface(verts[face] * norm, gv * norm, gf).mean()), 3),
            "mesh/G.ply, fit/S_final_sfm.ply",
        )
        outer_path = d / "fit" / "S_outer_sfm.ply"
        if outer_path.is_file():
            outer = fitted_mesh(d / "fit", "S_outer_sfm", model)
            og = g_scale(outer[head], centre, gv, gf)
            put("outer_g_scale", None if og is None else round(og, 4), "fit/S_outer_sfm.ply")
        else:
            put("outer_g_scale", None, "fit/S_outer_sfm.ply")
        if views:
            from headfit.evaluate.crown import crown_seen_share

            centres = np.array([v.centre for v in views.values()])
            put(
                "azimuth_coverage_deg",
                round(azimuth_coverage_deg(centres, centre, T.R[:, 1]), 1),
                "sfm/model, fit/stage2.json",
            )
            put(
                "crown_seen_share",
                round(crown_seen_share(model, verts, views.values()), 4),
                "sfm/model, fit/stage2.json",
            )
        else:
            put("azimuth_coverage_deg", None, "sfm/model")
            put("crown_seen_share", None, "sfm/model")
    else:
        for name in (
            "g_coverage",
            "g_scale",
            "face_to_G_mm",
            "outer_g_scale",
            "azimuth_coverage_deg",
            "crown_seen_share",
        ):
            put(name, None, "mesh/G.ply, fit/stage2.json, eval/metrics.json")
    motion_figures(sfm, stage2, put)
    if meta is not None and (d / "frames").is_dir():
        q = frame_quality(d / "frames", [f["file"] for f in meta["frames"]])
        put("sharpness", round(q["sharpness"], 2), "frames/")
        put("badly_exposed_share", round(q["badly_exposed_share"], 4), "frames/")
    else:
        put("sharpness", None, "frames/")
        put("badly_exposed_share", None, "frames/")
    return figures, source


def motion_figures(sfm: dict[str, Any], stage2: dict[str, Any] | None, put) -> None:
    """`sitter_motion_mm` and `sitter_turn_deg` from the SfM summary's `head_frame`
    record (shifts in the written model's units, turned into mm by stage 2's scale);
    None where the summary predates the record, nothing where the cameras are the
    room's or imported (the motion was not measured)."""
    from headfit.fit.records import sim_from_record

    src = "sfm/summary.json, fit/stage2.json"
    if not sfm or "head_frame" not in sfm:
        put("sitter_motion_mm", None, src)
        return
    motion = (sfm.get("head_frame") or {}).get("motion")
    if not motion:
        return
    put("sitter_turn_deg", motion.get("turn_p95_deg"), "sfm/summary.json")
    if stage2 is None or "T" not in stage2:
        put("sitter_motion_mm", None, src)
        return
    s = sim_from_record(stage2["T"]).s  # SfM units per model mm
    put("sitter_motion_mm", round(float(motion["shift_p95"]) / s, 2), src)


# (figure, kind, check bound field, failed bound field or None, what the fault means)
RULES: tuple[tuple[str, str, str, str | None, str], ...] = (
    ("registered_fraction", "min", "min_registered_fraction", None, "few frames registered"),
    ("reprojection_error_px", "max", "max_reprojection_px", None, "SfM reprojection error high"),
    (
        "azimuth_coverage_deg",
        "min",
        "min_azimuth_coverage_deg",
        "fail_azimuth_coverage_deg",
        "the registered views cover only part of the orbit around the head",
    ),
    (
        "face_disagreement",
        "max",
        "max_face_disagreement",
        None,
        "many fit frames carry another face, or landmarks that disagree with the head",
    ),
    ("stage1_rms_iod", "max", "max_stage1_rms_iod", None, "stage 1 far from its landmarks"),
    (
        "stage2_rms_iod",
        "max",
        "max_stage2_rms_iod",
        "fail_stage2_rms_iod",
        "stage 2 far from its landmarks",
    ),
    (
        "g_coverage",
        "min",
        "min_g_coverage",
        "fail_g_coverage",
        "G covers only part of the fitted head (a fragment of the head was reconstructed)",
    ),
    (
        "g_scale_error",
        "max",
        "max_g_scale_error",
        "fail_g_scale_error",
        "S_final's face has the wrong scale against G",
    ),
    (
        "outer_g_scale_error",
        "max",
        "max_g_scale_error",
        "fail_g_scale_error",
        "the hair layer S_outer has the wrong size against G",
    ),
    ("face_to_G_mm", "max", "max_face_to_g_mm", None, "S_final's face far from G"),
    (
        "outer_chamfer_G_mm",
        "max",
        "max_chamfer_g_mm",
        "fail_chamfer_g_mm",
        "S_outer's scalp far from G",
    ),
    (
        "hair_thickness_mean_mm",
        "max",
        "max_hair_mean_mm",
        None,
        "the hair layer is thicker than hair (mean over the scalp)",
    ),
    (
        "hair_spike_share",
        "max",
        "max_hair_spike_share",
        None,
        "the hair layer is made of spikes (share of its scalp vertices cut back)",
    ),
    ("scalp_features", "min", "min_scalp_features", None, "few scalp features for stage 2"),
    (
        "crown_seen_share",
        "min",
        "min_crown_seen",
        None,
        "the crown was not filmed from above (share of it seen within 45 degrees by two frames)",
    ),
    (
        "sitter_motion_mm",
        "max",
        "max_sitter_motion_mm",
        "fail_sitter_motion_mm",
        "the sitter moved",
    ),
    ("sharpness", "min", "min_sharpness", None, "the frames are blurred"),
    (
        "badly_exposed_share",
        "max",
        "max_badly_exposed_share",
        None,
        "many frames under- or over-exposed",
    ),
)


def judge(figures: dict[str, Any], cfg: QcConfig) -> tuple[str, list[dict[str, Any]]]:
    """The verdict and its reasons from the figures (see `RULES`)."""
    figures = dict(figures)
    for scale in ("g_scale", "outer_g_scale"):
        if figures.get(scale) is not None:
            figures[f"{scale}_error"] = abs(float(figures[scale]) - 1.0)
        elif scale in figures:
            figures[f"{scale}_error"] = None
    reasons: list[dict[str, Any]] = []
    for name, kind, check_f, fail_f, what in RULES:
        if name not in figures:
            continue
        v = figures[name]
        if v is None:
            src = name.removesuffix("_error") if name.endswith("g_scale_error") else name
            reasons.append(
                {
                    "figure": src,
                    "level": "check",
                    "value": None,
                    "reason": f"{src} is missing (an older or partial results folder)",
                }
            )
            continue

        def bad(b: float, v: float = float(v), kind: str = kind) -> bool:
            return v < b if kind == "min" else v > b

        level = None
        bound = getattr(cfg, check_f)
        if fail_f is not None and bad(getattr(cfg, fail_f)):
            level, bound, field = "failed", getattr(cfg, fail_f), fail_f
        elif bad(bound):
            level, field = "check", check_f
        if level:
            op = "below" if kind == "min" else "above"
            shown = f"{name} {float(v):.3g}"
            if name.endswith("g_scale_error"):
                scale = name.removesuffix("_error")
                shown = f"{scale} {float(figures[scale]):.3f}, off by {float(v):.3g}"
            if name == "sitter_motion_mm":  # the reason a clinician reads: how far
                what = f"the sitter moved by {float(v):.1f} mm relative to the room"
                shown = f"{name} {float(v):.3g} (the head's shift, 95th percentile)"
            reasons.append(
                {
                    "figure": name,
                    "level": level,
                    "value": v,
                    "bound": bound,
                    "reason": f"{what}: {shown}, {op} qc.{field}={bound:g}",
                }
            )
    levels = {r["level"] for r in reasons}
    verdict = "failed" if "failed" in levels else "check" if levels else "ok"
    return verdict, reasons


def run(
    video_dir: Path | str,
    out_path: Path | str,
    cfg: QcConfig | None = None,
    model_spec: str = "open",
    video: str = "",
) -> dict[str, Any]:
    """Write `qc.json` for one video's results folder."""
    cfg = cfg or QcConfig()
    video_dir = Path(video_dir)
    if not video_dir.is_dir():
        raise InputError(video_dir, "results folder not found")
    figures, source = measure(video_dir, model_spec, cfg)
    verdict, reasons = judge(figures, cfg)
    record = {
        "schema_version": SCHEMA_VERSION,
        "video": video or str(video_dir),
        "verdict": verdict,
        "reasons": reasons,
        "figures": figures,
        "sources": source,
        "config": dataclasses.asdict(cfg),
    }
    atomic.write_json(out_path, record)
    log.info(
        "%s: qc %s%s",
        record["video"],
        verdict,
        "".join(f"; {r['reason']}" for r in reasons),
    )
    return record
