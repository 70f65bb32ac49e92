"""The head's outline in a frame from the frame itself, started from G's mask.

G's silhouette stops where G stops: at the top of a bald head, where the plane sweep
finds too little texture, G has a hole and its silhouette runs below the scalp (or
along the hole's rim). The frame still shows the head against the room there. A
colour segmentation (OpenCV's GrabCut: Gaussian mixtures of the head's and the
background's colours, a graph cut that follows image edges) started from G's mask
finds that outline:

- G's mask shrunk by `core` of its size is the head for certain;
- the rest of G's mask is probably head;
- around the rim of a hole in G (mask value RIM, see `headfit.recon.silhouettes`) a
  band of `band` of its size is probably background: the cut decides there only.
  Elsewhere G's mask stands as it is (`tolerance` > 0 also lets the cut move the
  rest of G's outline by that much): where G is whole its depth maps agreed, and
  its outline is sharper than a colour cut's (on the textured benchmark head a
  cut free to move the whole outline by 1.5% made S_final's Chamfer distance to G
  18% worse); a room of the head's colours cannot pull it away there either;
- only the components that hold the certain head are kept.

The cut runs on a crop around the head, scaled so that the square root of G's mask
area is `cut_size` px (never enlarged): about a second a frame whatever the photo's
size. A cut that changes more than `max_change` of G's mask is not trusted: the
frame keeps G's mask, and the summary says so. Sizes are fractions of the square
root of G's mask area (px), so the same options fit a portrait photo and a 4K
landscape frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from headfit.core.errors import HeadfitError

RIM = 128  # = headfit.core.render.RIM (that module imports Open3D)
NO_RIM = "no hole's rim in the frame"  # G's mask is the outline there: nothing to cut


@dataclass(frozen=True)
class SilhouetteConfig:
    """Options of the silhouettes stage (config section `silhouettes`)."""

    # image: G's mask refined to the head's outline in the frame near the rims of
    # G's holes (GrabCut); none: G's mask as is (the paper)
    refine: str = "image"
    band: float = 0.2  # how far the outline may move from a hole's rim, of sqrt(G's area)
    tolerance: float = 0.0  # and from the rest of G's outline (0: it stays)
    core: float = 0.03  # G's mask shrunk by this is the head for certain
    cut_size: int = 256  # the cut runs where sqrt(G's mask area) is this many px
    iterations: int = 4  # GrabCut's
    max_change: float = 0.25  # of G's mask area: a larger change keeps G's mask
    # G's surface that came from the dense stage's visual hull (dense/hull.ply):
    # rims: keep it, the cut decides along it; drop: cast G without it, its holes'
    # rims cut as any; keep: its outline stands (it errs outward)
    hull_surface: str = "rims"

    def __post_init__(self) -> None:
        if self.hull_surface not in ("drop", "rims", "keep"):
            raise HeadfitError(
                f"silhouettes: hull_surface must be drop, rims or keep, not {self.hull_surface!r}"
            )
        if self.refine not in ("none", "image"):
            raise HeadfitError(f"silhouettes: refine must be none or image, not {self.refine!r}")
        if not (0 <= self.tolerance <= self.band <= 1 and 0 <= self.core < self.band):
            raise HeadfitError("silhouettes: 0 <= tolerance <= band <= 1, 0 <= core < band")
        if self.iterations < 1 or self.max_change <= 0 or self.cut_size < 16:
            raise HeadfitError("silhouettes: iterations >= 1, max_change > 0, cut_size >= 16")


def _disc(radius: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))


def _shrink_any(mask: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """uint8 mask resized to `size` (w, h), set wherever any source pixel was: a
    one-pixel rim must not vanish when the crop shrinks."""
    return (cv2.resize(mask.astype(np.float32), size, interpolation=cv2.INTER_AREA) > 0).astype(
        np.uint8
    )


def refine(image: np.ndarray, g_mask: np.ndarray, cfg: SilhouetteConfig) -> tuple[np.ndarray, dict]:
    """The head's mask (uint8, 255 head) in `image` (H, W, 3 BGR) from G's mask
    (H, W, nonzero where G is, RIM on a hole's rim), and figures: pixels added and
    removed, and whether the cut was kept (`refined`) or G's mask returned (with the
    `reason`)."""
    g = (g_mask > 0).astype(np.uint8)
    if image.shape[:2] != g.shape:
        raise HeadfitError(
            f"silhouettes: frame {image.shape[:2]} and mask {g.shape} differ in size"
        )
    area = int(g.sum())
    out = {"added_px": 0, "removed_px": 0, "refined": False}
    if area == 0:
        return g * 255, {**out, "reason": "G is not in the frame"}
    size = np.sqrt(area)
    margin = int(np.ceil(cfg.band * size))
    H, W = g.shape
    ys, xs = np.nonzero(g)
    y0, y1 = max(0, ys.min() - margin), min(H, ys.max() + margin + 1)
    x0, x1 = max(0, xs.min() - margin), min(W, xs.max() + margin + 1)
    crop_g, crop_i = g[y0:y1, x0:x1], image[y0:y1, x0:x1]
    h, w = crop_g.shape
    scale = min(1.0, cfg.cut_size / size)
    sw, sh = max(8, round(w * scale)), max(8, round(h * scale))
    small_i = cv2.resize(crop_i, (sw, sh), interpolation=cv2.INTER_AREA)
    small_g = cv2.resize(crop_g, (sw, sh), interpolation=cv2.INTER_NEAREST)
    small_rim = _shrink_any(g_mask[y0:y1, x0:x1] == RIM, (sw, sh))
    s = sw / w
    region = small_rim.copy()  # where the cut decides; elsewhere G's mask stands
    if small_rim.any():
        region = cv2.dilate(small_rim, _disc(max(1, round(margin * s))))
    if cfg.tolerance > 0:
        edge = small_g & (1 - cv2.erode(small_g, np.ones((3, 3), np.uint8)))
        region |= cv2.dilate(edge, _disc(max(1, round(cfg.tolerance * size * s))))
    if not region.any():
        return g * 255, {**out, "reason": NO_RIM}
    label = np.where(small_g > 0, cv2.GC_FGD, cv2.GC_BGD).astype(np.uint8)
    label[(region > 0) & (small_g > 0)] = cv2.GC_PR_FGD
    label[(region > 0) & (small_g == 0)] = cv2.GC_PR_BGD
    sure = cv2.erode(small_g, _disc(max(1, round(cfg.core * size * s))))
    if not sure.any():
        return g * 255, {**out, "reason": "G's mask is too thin to start from"}
    label[sure > 0] = cv2.GC_FGD
    bgd, fgd = np.zeros((1, 65)), np.zeros((1, 65))
    cv2.setRNGSeed(0)  # the mixtures start from k-means: the same cut every run
    cv2.grabCut(small_i, label, None, bgd, fgd, cfg.iterations, cv2.GC_INIT_WITH_MASK)
    head = ((label == cv2.GC_FGD) | (label == cv2.GC_PR_FGD)).astype(np.uint8)
    _, comp = cv2.connectedComponents(head)
    held = np.unique(comp[sure > 0])
    head = np.isin(comp, held[held > 0]).astype(np.float32)
    # back to the crop's size: a linear ramp thresholded at one half keeps the cut's
    # outline where it was instead of a staircase of coarse pixels; outside the
    # region, G's own full-resolution mask
    cut = cv2.resize(head, (w, h), interpolation=cv2.INTER_LINEAR) >= 0.5
    inside = cv2.resize(region, (w, h), interpolation=cv2.INTER_NEAREST) > 0
    mask = g.copy()
    mask[y0:y1, x0:x1] = np.where(inside, cut, crop_g > 0)
    added, removed = int((mask & (1 - g)).sum()), int((g & (1 - mask)).sum())
    out.update(added_px=added, removed_px=removed)
    if added + removed > cfg.max_change * area:
        return g * 255, {
            **out,
            "reason": f"the cut changes {(added + removed) / area:.0%} of G's mask",
        }
    return mask * 255, {**out, "refined": True}
