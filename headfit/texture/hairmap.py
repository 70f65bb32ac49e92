"""Hair or skin on the scalp map, and hair coverage per zone.

Each pixel of the scalp map (`scalpmap`) that the frames saw squarely (two frames
within 45 degrees of its normal: a view from the side paints the crown with the
room behind it) is told hair, skin or undecided by its albedo against the
subject's own skin, learnt from their forehead and cheeks in the same texture
(`headfit.fit.hair_colour`: brightness and hue, in the skin's own spreads):

- hair: darker than the skin, or of another hue, by more than `k_hair` spreads;
- skin: within `k_skin` spreads of it on both, and not paler by `k_hair`;
- undecided: the rest. Between the two bands colour is not sure; paler than the
  skin or greyer is grey or white hair on fair skin, or a bald scalp's sheen, which
  colour cannot tell apart. A pixel of the skin's colour where the hair layer
  (S_outer over S_final) is thicker than `layer_mm` is undecided too: the
  geometry says hair of the skin's colour (grey or fair hair on fair skin).

Its confidence (0-1) is how far the pixel lies from the middle of the band
between `k_skin` and `k_hair`, in half-bands (0 for a paler, undecided pixel).

A bald patch inside hair (a thinned crown) is an exception to the thick-layer
rule: the reconstruction bridges the patch, so S_outer stands a hair's thickness
above it, and the scalp's skin is lit more than the face's, so it reads brighter.
An island of the skin's hue (within `k_skin` on darkness and hue, not greyer by
`k_hair`, brighter by at most `k_bright`) that is not a strand (it survives an
opening of `ISLAND_OPEN_MM`), holds at least `island_mm2`, and is ringed by the
subject's own hair colour (`ISLAND_RING_MM` around it: at least `ISLAND_RING_HAIR`
hair, at most `ISLAND_RING_BARE` skin or unseen) is skin, with confidence
`ISLAND_CONFIDENCE`. Where no colour tells the hair from the skin (hair of the
skin's colour, a sculpted bust) no ring is of hair, and the rule never applies.

Hair coverage of a zone (`headfit.models.zones`) is the hair's share of the
zone's decided area, the area on the textured surface (mm^2 per pixel from the
surface's own points); beside it the share of the zone seen squarely and the share
of the seen area left undecided.

Between two visits, a zone's change in coverage is judged against the visits' own
noise (`headfit.evaluate.coverage`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from headfit.fit.hair_colour import colour_scores, skin_model
from headfit.models.model import MorphableModel
from headfit.models.zones import ZONES

UNSEEN, SKIN, HAIR, UNDECIDED = 0, 1, 2, 3
CLASSES = ("unseen", "skin", "hair", "undecided")
# the skin's reference on the mean shape (model mm): the forehead's band between
# the brows and the hairline, and the cheeks
FOREHEAD_ABOVE_BROWS_MM = (12.0, 35.0)
FOREHEAD_HALF_WIDTH_MM = 35.0
CHEEK_RADIUS_MM = 18.0
# a bald patch inside hair (module doc). On the synthetic thinned crown the patch's
# ring is 54% hair and none of it bare; the light strands of the hair around it,
# also of the skin's colour, are under 1 mm wide.
ISLAND_OPEN_MM = 1.0
ISLAND_RING_MM = 3.0
ISLAND_RING_HAIR = 0.3
ISLAND_RING_BARE = 0.1
ISLAND_CONFIDENCE = 0.5


@dataclass(frozen=True)
class HairMap:
    """Per scalp-map pixel (S, S): class (`CLASSES` index), confidence 0-1, and the
    surface area (mm^2) each pixel stands for."""

    classes: np.ndarray
    confidence: np.ndarray
    area_mm2: np.ndarray


def skin_vertices(model: MorphableModel) -> np.ndarray:
    """(V,) bool: the face's vertices whose colour is the subject's skin: the
    forehead above the brows and the cheeks (the mean shape's landmarks)."""
    mean = model.mean
    lm = model.landmarks(mean)
    face = model.regions["face"]
    brows = float(lm[[19, 24], 1].mean())
    lo, hi = FOREHEAD_ABOVE_BROWS_MM
    forehead = (
        (mean[:, 1] > brows + lo)
        & (mean[:, 1] < brows + hi)
        & (np.abs(mean[:, 0] - lm[27, 0]) < FOREHEAD_HALF_WIDTH_MM)
    )
    cheeks = np.zeros(len(mean), bool)
    for jaw, nose in ((2, 31), (14, 35)):
        c = 0.5 * (lm[jaw] + lm[nose])
        cheeks |= np.linalg.norm(mean - c, axis=1) < CHEEK_RADIUS_MM
    return face & (forehead | cheeks)


def pixel_areas(points_mm: np.ndarray) -> np.ndarray:
    """(S, S) mm^2: the surface area each map pixel stands for, from the map's
    points (S, S, 3) (NaN off the head: area 0)."""
    p = np.asarray(points_mm, np.float64)
    dx = np.gradient(p, axis=1)
    dy = np.gradient(p, axis=0)
    a = np.linalg.norm(np.cross(dx, dy), axis=2)
    return np.where(np.isfinite(a), a, 0.0)


def classify(
    rgb: np.ndarray,
    seen: np.ndarray,
    face_rgb: np.ndarray,
    k_hair: float,
    k_skin: float,
    layer: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """Classes (N,) and confidences (N,) of colours rgb (N, 3) in [0, 1] seen where
    `seen` (N,), against the skin of face_rgb (M, 3), and the skin's record.
    `layer` (N,) bool: where the hair layer is thick (skin-coloured hair is then
    undecided). Without enough face to learn the skin from, every seen pixel is
    undecided."""
    cls = np.full(len(rgb), UNSEEN, np.int8)
    conf = np.zeros(len(rgb), np.float32)
    fit = skin_model(face_rgb)
    if fit is None:
        cls[seen] = UNDECIDED
        n = int(np.isfinite(face_rgb).all(axis=1).sum())
        return cls, conf, {"reason": f"the face is seen in too few points ({n}) for its skin"}
    centre, spread = fit
    sc = colour_scores(rgb[seen], centre, spread)
    s = np.maximum(sc["darker"], sc["hue"])
    hair = s > k_hair
    skin = ~hair & (s < k_skin) & (sc["paler"] < k_hair)
    thick = np.zeros(len(s), bool) if layer is None else layer[seen]
    skin &= ~thick
    c = np.full(len(s), UNDECIDED, np.int8)
    c[hair], c[skin] = HAIR, SKIN
    cls[seen] = c
    mid, half = 0.5 * (k_hair + k_skin), 0.5 * (k_hair - k_skin)
    cf = np.clip(np.abs(s - mid) / half, 0.0, 1.0)
    cf[(c == UNDECIDED) & ((sc["paler"] >= k_hair) | thick)] = 0.0
    conf[seen] = cf
    skin_rgb = np.median(face_rgb[np.isfinite(face_rgb).all(axis=1)], axis=0)
    return (
        cls,
        conf,
        {
            "skin_rgb": [round(float(x), 4) for x in skin_rgb],
            "skin_spread": [round(float(x), 4) for x in spread],
            "k_hair": k_hair,
            "k_skin": k_skin,
            "skin_coloured_on_thick_layer": int((thick & ~hair).sum()),
        },
    )


def skin_hued(
    rgb: np.ndarray,
    seen: np.ndarray,
    face_rgb: np.ndarray,
    k_hair: float,
    k_skin: float,
    k_bright: float,
) -> np.ndarray:
    """(N,) bool: colours rgb (N, 3) seen where `seen` (N,) of the skin's hue and
    darkness (within k_skin), not greyer by k_hair, brighter by at most k_bright
    (spreads of the skin of face_rgb): where a bald patch may be."""
    out = np.zeros(len(rgb), bool)
    fit = skin_model(face_rgb)
    if fit is None:
        return out
    sc = colour_scores(rgb[seen], *fit)
    out[seen] = (
        (np.maximum(sc["darker"], sc["hue"]) < k_skin)
        & (sc["greyer"] < k_hair)
        & (sc["brighter"] < k_bright)
    )
    return out


def skin_islands(
    classes: np.ndarray, candidate: np.ndarray, area_mm2: np.ndarray, min_mm2: float
) -> np.ndarray:
    """(S, S) bool: the undecided pixels of `candidate` (S, S) that form bald
    patches inside hair (module doc), from the map's classes and pixel areas."""
    on = area_mm2 > 0
    if not on.any():
        return np.zeros_like(candidate)
    px_mm = float(np.sqrt(np.median(area_mm2[on])))  # the map's pixel, mm

    def disc(mm: float) -> np.ndarray:
        r = max(1, round(mm / px_mm))
        return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))

    undecided = candidate & (classes == UNDECIDED)
    # strands of the skin's colour are thinner than the opening; a patch is not
    opened = cv2.morphologyEx(undecided.astype(np.uint8), cv2.MORPH_OPEN, disc(ISLAND_OPEN_MM))
    n, label = cv2.connectedComponents(opened, connectivity=8)
    ring_k = disc(ISLAND_RING_MM)
    out = np.zeros(candidate.shape, bool)
    for i in range(1, n):
        island = label == i
        if area_mm2[island].sum() < min_mm2:
            continue
        ring = (cv2.dilate(island.astype(np.uint8), ring_k) > 0) & ~undecided
        k = int(ring.sum())
        if k == 0:
            continue
        hair = (ring & (classes == HAIR)).sum() / k
        bare = (ring & ((classes == SKIN) | (classes == UNSEEN))).sum() / k
        if hair >= ISLAND_RING_HAIR and bare <= ISLAND_RING_BARE:
            out |= island
    return out


def hair_map(
    image: np.ndarray,
    seen: np.ndarray,
    points_mm: np.ndarray,
    face_rgb: np.ndarray,
    k_hair: float,
    k_skin: float,
    layer_mm: np.ndarray | None = None,
    min_layer_mm: float = 3.0,
    k_bright: float = 6.0,
    island_mm2: float = 100.0,
) -> tuple[HairMap, dict[str, Any]]:
    """The scalp map's hair map from its image (S, S, 3) in [0, 1], the pixels seen
    squarely (S, S), their points on the textured surface (S, S, 3, model mm), the
    face's skin colours (M, 3) and the hair layer's thickness per pixel (S, S, mm;
    None: colour alone), with its bald patches inside hair (`skin_islands`)."""
    S = image.shape[0]
    rgb, flat_seen = image.reshape(-1, 3), seen.ravel()
    thick = None if layer_mm is None else (np.nan_to_num(layer_mm) > min_layer_mm).ravel()
    cls, conf, rec = classify(rgb, flat_seen, face_rgb, k_hair, k_skin, thick)
    cls, conf = cls.reshape(S, S), conf.reshape(S, S)
    area = pixel_areas(points_mm)
    if "reason" not in rec:
        hued = skin_hued(rgb, flat_seen, face_rgb, k_hair, k_skin, k_bright).reshape(S, S)
        island = skin_islands(cls, hued, area, island_mm2)
        cls[island], conf[island] = SKIN, ISLAND_CONFIDENCE
        n, _ = cv2.connectedComponents(island.astype(np.uint8), connectivity=8)
        rec["bald_patches"] = {"count": n - 1, "area_mm2": round(float(area[island].sum()), 1)}
    return HairMap(cls, conf, area), rec


def zone_coverage(hm: HairMap, zones: np.ndarray) -> dict[str, dict[str, float | None]]:
    """Per zone: its area on the textured surface (mm^2), the share seen squarely,
    the hair's share of the decided area (%, None where nothing was decided), and
    the undecided share of the seen area."""
    out: dict[str, dict[str, float | None]] = {}
    for i, name in enumerate(ZONES):
        z = zones == i
        area = float(hm.area_mm2[z].sum())
        w = {c: float(hm.area_mm2[z & (hm.classes == c)].sum()) for c in (SKIN, HAIR, UNDECIDED)}
        seen = w[SKIN] + w[HAIR] + w[UNDECIDED]
        decided = w[SKIN] + w[HAIR]
        out[name] = {
            "area_mm2": round(area, 1),
            "decided_mm2": round(decided, 1),
            "seen_share": round(seen / area, 4) if area else None,
            "hair_pct": round(100.0 * w[HAIR] / decided, 2) if decided else None,
            "undecided_share": round(w[UNDECIDED] / seen, 4) if seen else None,
        }
    return out
