"""The subject's face in every frame, checked against the reconstruction.

The landmarks stage sees one frame at a time. In a photo set, another bust in the
background or a poster is as much a face as the subject's, and nothing ties one
photo to the next. Once SfM and G exist, the subject is the face whose 68 points
agree with the others across frames:

1. each near-frontal candidate face (frame, face) whose inner landmarks (iBUG 17-67)
   mostly hit G, cast through its frame's camera, is a hypothesis: those 3D points
   (SfM space);
2. a hypothesis' support is the set of frames that hold a candidate within `tau` of
   it: the RMS distance between the hypothesis' points projected into that frame
   and the candidate's points, as a share of the candidate's inter-ocular distance
   (points 36 and 45, px);
3. the hypothesis with the most support wins (ties: the smaller sum of residuals
   truncated at `tau`), its 3D points are re-estimated from the candidates it
   supports (per landmark, the median of their casts onto G), twice;
4. each frame's subject is its candidate nearest that consensus, if within `tau`;
   a frame whose candidates all disagree has no subject face (a bystander, a
   poster, a face the detector invented), and is listed with its residual.

Never a minority. The candidates that disagree with the consensus are tested for
a rival: two of them, in two frames, whose points triangulate to one face within
`tau` (another bust, a poster, a second person), with the frames that agree with
it. The consensus must hold more frames than the largest rival, and at least
`min_share` of the frames whose faces agree with the consensus or with a rival;
otherwise the video stops. A frame whose faces agree with nothing holds a detector
or predictor failure (the 68-point predictor on a profile, typically) and counts for
neither side.

Output `fit/faces.json`: `landmarks.json`'s layout (frames with their `face`,
`frontal`, and the `fit`/`withheld` split, made again over the frames that pass)
plus every candidate's residual and the consensus record. The fit and the
evaluation read it in place of `landmarks.json`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from headfit.core.cameras import Camera
from headfit.core.errors import HeadfitError
from headfit.core.log import get_logger
from headfit.faces.landmarks import split_fit_withheld

log = get_logger()
INNER = np.arange(17, 68)  # iBUG points without the jawline (the jaw's contour slides)
SCHEMA_VERSION = 1


@dataclass(frozen=True)
class SubjectConfig:
    tau: float = 0.15  # consensus tolerance: landmark RMS / inter-ocular distance
    min_hits: float = 0.6  # share of a hypothesis' inner landmarks that must hit G
    min_share: float = 0.5  # share of the frames with a face the consensus must hold
    max_hypotheses: int = 80  # at most this many (evenly spread) are tried

    def __post_init__(self) -> None:
        if not 0 < self.tau <= 2 or not 0 < self.min_hits <= 1 or not 0 < self.min_share <= 1:
            raise HeadfitError("subject: tau in (0, 2], min_hits and min_share in (0, 1]")


def cast_on_g(scene, view: Camera, points_px: np.ndarray) -> np.ndarray:
    """(N, 3) SfM-space points where the rays through `points_px` (N, 2) first hit G;
    NaN where a ray misses."""
    rays = view.rays(points_px)
    th = scene.cast(rays)["t_hit"].astype(np.float64)
    p = rays[:, :3] + th[:, None] * rays[:, 3:]
    p[~np.isfinite(th)] = np.nan
    return p


@dataclass
class _Candidates:
    """Every near-frontal candidate of the registered frames, as arrays."""

    frame: np.ndarray  # (C,) index into `files`
    slot: np.ndarray  # (C,) the candidate's index in its frame's list
    xy: np.ndarray  # (C, 51, 2) undistorted normalised coordinates of the inner points
    R: np.ndarray  # (C, 3, 3) cam_from_world of the frame
    t: np.ndarray  # (C, 3)
    focal: np.ndarray  # (C,) px
    iod: np.ndarray  # (C,) px
    files: list[str]

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(C,) whether the projection of the centroid of SfM-space points (K, 3) falls
        on each candidate's face: within the extent of its inner points, grown by half
        of it on every side."""
        c = np.nanmean(points, axis=0)
        P = np.einsum("cij,j->ci", self.R, c) + self.t
        front = P[:, 2] > 1e-9
        xy = P[:, :2] / np.where(front, P[:, 2], 1.0)[:, None]
        lo, hi = self.xy.min(axis=1), self.xy.max(axis=1)
        m = 0.5 * (hi - lo)
        return front & np.all((xy >= lo - m) & (xy <= hi + m), axis=1)

    def residuals(self, points: np.ndarray) -> np.ndarray:
        """(C,) RMS / IOD of every candidate against SfM-space points (51, 3) (NaN
        rows of `points` are left out; inf with fewer than 10 usable points)."""
        ok = np.isfinite(points).all(axis=1)
        P = np.einsum("cij,kj->cki", self.R, points[ok]) + self.t[:, None, :]
        z = P[..., 2]
        front = z > 1e-9
        xn = P[..., :2] / np.where(front, z, 1.0)[..., None]
        d2 = ((xn - self.xy[:, ok]) ** 2).sum(-1) * (self.focal**2)[:, None]
        d2 = np.where(front, d2, np.nan)
        n = np.isfinite(d2).sum(1)
        rms = np.sqrt(np.nanmean(np.where(n[:, None] > 0, d2, 0.0), axis=1)) / self.iod
        return np.where(n >= 10, rms, np.inf)


def _candidates(lm: dict[str, Any], views: dict[str, Camera]) -> tuple[_Candidates, list]:
    rows: list[tuple[int, int, np.ndarray, Camera]] = []
    files = [r["file"] for r in lm["frames"]]
    for i, rec in enumerate(lm["frames"]):
        view = views.get(rec["file"])
        if view is None:
            continue
        for j, c in enumerate(frame_candidates(rec)):
            if c.get("frontal", True):
                rows.append((i, j, np.asarray(c["points"], float), view))
    if not rows:
        return _Candidates(
            np.zeros(0, int),
            np.zeros(0, int),
            np.zeros((0, len(INNER), 2)),
            np.zeros((0, 3, 3)),
            np.zeros((0, 3)),
            np.zeros(0),
            np.zeros(0),
            files,
        ), rows
    return _Candidates(
        np.array([r[0] for r in rows]),
        np.array([r[1] for r in rows]),
        np.array([r[3].normalized(r[2][INNER]) for r in rows]),
        np.array([r[3].R for r in rows]),
        np.array([r[3].t for r in rows]),
        np.array([r[3].focal for r in rows]),
        np.array([max(float(np.linalg.norm(r[2][36] - r[2][45])), 1.0) for r in rows]),
        files,
    ), rows


def frame_candidates(rec: dict[str, Any]) -> list[dict[str, Any]]:
    """A landmarks.json frame's candidate faces (older files list only the chosen)."""
    if "candidates" in rec:
        return rec["candidates"]
    return [rec["face"]] if rec.get("face") else []


def _support(res: np.ndarray, frame: np.ndarray, tau: float) -> tuple[int, float, np.ndarray]:
    """Frames supporting a hypothesis, its truncated cost and each frame's best
    candidate residual (inf for frames without candidates)."""
    best = np.full(frame.max() + 1, np.inf)
    np.minimum.at(best, frame, res)
    has = np.isin(np.arange(len(best)), frame)
    n = int((best[has] <= tau).sum())
    cost = float(np.minimum(best[has], tau).sum())
    return n, cost, best


def triangulate(
    xy_a: np.ndarray,
    Ra: np.ndarray,
    ta: np.ndarray,
    xy_b: np.ndarray,
    Rb: np.ndarray,
    tb: np.ndarray,
) -> np.ndarray:
    """(P, K, 3) points triangulated (linear, DLT) from pairs of views: normalised
    coordinates `xy_*` (P, K, 2) and cam_from_world `R_*` (P, 3, 3), `t_*` (P, 3)."""
    Pa = np.concatenate([Ra, ta[:, :, None]], axis=2)  # (P, 3, 4)
    Pb = np.concatenate([Rb, tb[:, :, None]], axis=2)
    rows = []
    for xy, P in ((xy_a, Pa), (xy_b, Pb)):
        for d in range(2):
            rows.append(xy[..., d, None] * P[:, None, 2, :] - P[:, None, d, :])
    A = np.stack(rows, axis=2)  # (P, K, 4, 4)
    _, _, vt = np.linalg.svd(A)
    X = vt[..., -1, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        return X[..., :3] / X[..., 3:]


def face_shape_error(points: np.ndarray, template: np.ndarray) -> float:
    """RMS distance of 3D landmarks (51, 3) from a similarity of the template face's
    (51, 3), in units of the template's outer-eye-corner distance: a real face is a
    few percent off, points that triangulated from predictor failures are not."""
    from headfit.core.geometry import umeyama

    ok = np.isfinite(points).all(axis=1)
    if ok.sum() < 10:
        return float("inf")
    try:
        sim = umeyama(template[ok], points[ok])
    except HeadfitError:
        return float("inf")
    d = np.linalg.norm(sim.apply(template[ok]) - points[ok], axis=1)
    iod = sim.s * np.linalg.norm(template[36 - 17] - template[45 - 17])
    return float(np.sqrt((d**2).mean()) / max(iod, 1e-12))


def _rival(
    cands: _Candidates, pool: np.ndarray, tau: float, template: np.ndarray, max_pool: int = 60
) -> set[int]:
    """The frames of the largest set of candidates in `pool` (indices) that agree on
    one face other than the consensus: two candidates of two frames whose points
    triangulate within `tau` of both, with 5 degrees or more between the views,
    into a face shaped like the template (`face_shape_error` at most `tau`), and
    every candidate of the pool within `tau` of those points."""
    if len(pool) > max_pool:
        pool = pool[np.round(np.linspace(0, len(pool) - 1, max_pool)).astype(int)]
    ia, ib = np.triu_indices(len(pool), 1)
    a, b = pool[ia], pool[ib]
    keep = cands.frame[a] != cands.frame[b]
    a, b = a[keep], b[keep]
    if not len(a):
        return set()
    X = triangulate(cands.xy[a], cands.R[a], cands.t[a], cands.xy[b], cands.R[b], cands.t[b])
    best: set[int] = set()
    for k in range(len(a)):
        Xk = X[k]
        if not np.isfinite(Xk).all():
            continue
        centre = Xk.mean(0)
        ca = -cands.R[a[k]].T @ cands.t[a[k]]
        cb = -cands.R[b[k]].T @ cands.t[b[k]]
        u, v = ca - centre, cb - centre
        cos = u @ v / max(np.linalg.norm(u) * np.linalg.norm(v), 1e-12)
        if cos > np.cos(np.radians(5.0)):
            continue  # too little parallax for the pair to say anything
        res = cands.residuals(Xk)
        if max(res[a[k]], res[b[k]]) > tau or face_shape_error(Xk, template) > tau:
            continue
        frames = {int(cands.frame[c]) for c in pool if res[c] <= tau}
        if len(frames) > len(best):
            best = frames
    return best


def _consensus_points(casts: np.ndarray, chosen: np.ndarray) -> np.ndarray:
    """(51, 3) per-landmark median of the chosen candidates' casts onto G."""
    c = casts[chosen]
    out = np.full((c.shape[1], 3), np.nan)
    for k in range(c.shape[1]):
        h = c[:, k][np.isfinite(c[:, k]).all(axis=1)]
        if len(h):
            out[k] = np.median(h, axis=0)
    return out


def verify(
    lm: dict[str, Any],
    views: dict[str, Camera],
    scene,
    template: np.ndarray,
    cfg: SubjectConfig | None = None,
    name: str = "",
) -> dict[str, Any]:
    """The faces record (see the module docstring) of `landmarks.json`'s record `lm`.
    `template` (68, 3): a face's landmarks in 3D (the model's mean, mm)."""
    template = np.asarray(template, float)[INNER]
    cfg = cfg or SubjectConfig()
    cands, rows = _candidates(lm, views)
    n_with = len(set(cands.frame.tolist()))
    if n_with < 2:
        raise HeadfitError(
            f"{name}: {n_with} registered frames hold a near-frontal face "
            f"({sum(1 for r in lm['frames'] if frame_candidates(r))} frames with faces); "
            "the fit needs at least 2"
        )
    casts = np.array([cast_on_g(scene, r[3], r[2][INNER]) for r in rows])  # (C, 51, 3)
    hits = np.isfinite(casts).all(axis=2).mean(axis=1)
    hyp = np.flatnonzero(hits >= cfg.min_hits)
    if len(hyp) == 0:
        raise HeadfitError(
            f"{name}: no face's landmarks lie on G (best {hits.max():.0%} of the rays hit it, "
            f"need {cfg.min_hits:.0%}): G does not hold the face"
        )
    if len(hyp) > cfg.max_hypotheses:
        hyp = hyp[np.round(np.linspace(0, len(hyp) - 1, cfg.max_hypotheses)).astype(int)]
    best_key, best_h = None, -1
    for h in hyp:
        n, cost, _ = _support(cands.residuals(casts[h]), cands.frame, cfg.tau)
        key = (n, -cost)
        if best_key is None or key > best_key:
            best_key, best_h = key, int(h)
    points = casts[best_h]
    for _ in range(2):  # re-estimate the points from the candidates they support
        res = cands.residuals(points)
        _, _, best = _support(res, cands.frame, cfg.tau)
        chosen = np.flatnonzero((res <= cfg.tau) & (res == best[cands.frame]))
        chosen = chosen[hits[chosen] > 0]
        if len(chosen) == 0:
            break
        new = _consensus_points(casts, chosen)
        if np.isfinite(new).all(axis=1).sum() < 10:
            break
        points = new
    res = cands.residuals(points)
    n_support, _, best = _support(res, cands.frame, cfg.tau)
    agreeing = set(np.flatnonzero(best <= cfg.tau).tolist())
    rivals: list[set[int]] = []
    # A disagreeing candidate drawn around the subject's own face is the subject with
    # wrong points (the predictor on a profile); other faces are elsewhere in the frame.
    on_subject = cands.contains(points)
    pool = np.flatnonzero((res > cfg.tau) & ~on_subject)
    while len(pool) >= 2:
        group = _rival(cands, pool, cfg.tau, template)
        if len(group) < 2:
            break
        rivals.append(group)
        pool = pool[~np.isin(cands.frame[pool], list(group))]
    largest = max((len(g) for g in rivals), default=0)
    in_rivals = set().union(*rivals) - agreeing if rivals else set()
    need = max(2, largest + 1, math.ceil(cfg.min_share * (n_support + len(in_rivals))))
    if n_support < need:
        raise HeadfitError(
            f"{name}: the faces do not agree on one head: {n_support} of the {n_with} frames "
            f"with a near-frontal face agree on G, {largest} on another face "
            f"(rival groups: {[len(g) for g in rivals]}); need {need} (subject tau "
            f"{cfg.tau}, min_share {cfg.min_share})"
        )
    bad = {int(f) for f in cands.frame[(res > cfg.tau) & on_subject]} - agreeing
    return _record(lm, cands, res, best, points, cfg, n_with, n_support, best_h, in_rivals, bad)


def _record(
    lm: dict[str, Any],
    cands: _Candidates,
    res: np.ndarray,
    best: np.ndarray,
    points: np.ndarray,
    cfg: SubjectConfig,
    n_with: int,
    n_support: int,
    hypothesis: int,
    in_rivals: set[int],
    bad: set[int],
) -> dict[str, Any]:
    frames, frontal, rejected, changed = [], [], [], []
    for i, rec in enumerate(lm["frames"]):
        out = {k: v for k, v in rec.items() if k != "candidates"}
        all_c = [dict(c) for c in frame_candidates(rec)]
        mine = np.flatnonzero(cands.frame == i)
        for c in mine:
            all_c[cands.slot[c]]["residual_iod"] = round(float(res[c]), 4)
        out["candidates"] = all_c
        out["face"], out["frontal"] = None, False
        if len(mine):
            c = mine[np.argmin(res[mine])]
            if res[c] <= cfg.tau:
                face = all_c[cands.slot[c]]
                out["face"], out["frontal"] = face, True
                frontal.append(rec["file"])
                before = rec.get("face")
                if before is not None and before.get("box") != face.get("box"):
                    changed.append(rec["file"])
            else:
                rejected.append(
                    {
                        "file": rec["file"],
                        "residual_iod": round(float(best[i]), 4),
                        "n_candidates": len(mine),
                        # another face seen in several frames, the subject's face
                        # with points that do not fit it, or points that agree with
                        # nothing (a detector or predictor failure)
                        "reason": (
                            "another face"
                            if i in in_rivals
                            else "the subject's face, wrong points"
                            if i in bad
                            else "agree with no face"
                        ),
                    }
                )
        elif rec.get("face") is not None and not rec.get("frontal"):
            out["face"] = rec["face"]  # a profile or a back view: kept, not frontal
        frames.append(out)
    fit, withheld = split_fit_withheld(frontal)
    log.info(
        "subject: %d of %d frames with a face agree on G (tau %.2f IOD); %d rejected, "
        "%d changed to another face",
        n_support,
        n_with,
        cfg.tau,
        len(rejected),
        len(changed),
    )
    for r in rejected:
        log.info(
            "subject: %s rejected (%s): its faces are %.2f IOD from the consensus",
            r["file"],
            r["reason"],
            r["residual_iod"],
        )
    return {
        "schema_version": SCHEMA_VERSION,
        "frames": frames,
        "frontal": frontal,
        "fit": fit,
        "withheld": withheld,
        "consensus": {
            "tau_iod": cfg.tau,
            "frames_with_faces": n_with,
            "frames_agreeing": n_support,
            "frames_on_other_faces": len(in_rivals),
            "hypothesis": lm["frames"][int(cands.frame[hypothesis])]["file"],
            "points_sfm": [None if not np.isfinite(p).all() else p.tolist() for p in points],
            "rejected": rejected,
            "changed": changed,
        },
        "config": asdict(cfg),
        "landmarks_config": lm.get("config"),
        "convention": lm.get("convention"),
    }
