"""Hair with volume for the synthetic subjects (model space, mm).

The hair is a layer over the scalp: its outer surface is the skin pushed out along
the skin's normals by a smooth thickness field, on the model's own topology, so a
fitted head can be compared with it vertex by vertex. The styles span real heads:

- `crop` (2-6 mm), `short` (10-25 mm), `voluminous` (30-60 mm);
- `bun`: short hair tied back into a bun at the back of the head (up to 100 mm);
- `receding`: short hair whose front has receded (skin shows at the temples and
  the front of the scalp), `thin_crown`: short hair thinned to skin at the crown.

Any style's hairline can also recede by a given distance at the front and the
temples (`recede`: a second visit after hair loss).

Thicker on top than on the sides, thinning out towards the hairline, with a little
per-vertex unevenness and flyaway strands (thin ribbons standing out of the layer)
so that its outline is ragged. Its look: a base colour (`dark`, `fair`, or `black`
with little texture) and a strand texture that runs from the crown's whorl down
the head (fine stripes across the strands, slower changes along them).

Truth per subject (`truth/hair.npz`): the thickness per model vertex and the mask of
the scalp that hair covers; `truth/outer.ply`, the outer surface (the skin where no
hair grows).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from headfit.core.geometry import vertex_normals
from headfit.models.model import MorphableModel
from headfit.synth.config import HAIR_COLOURS, HAIR_STYLES

# (base albedo, strand contrast): dark brown, fair (blond), black with little texture
COLOURS = {
    "dark": ((0.16, 0.11, 0.08), 0.35),
    "fair": ((0.62, 0.50, 0.32), 0.30),
    "black": ((0.06, 0.05, 0.05), 0.08),
}
# thickness (mm) on top of the head: a range drawn per subject
THICKNESS = {
    "crop": (2.0, 6.0),
    "short": (10.0, 25.0),
    "voluminous": (30.0, 60.0),
    "bun": (12.0, 20.0),
    "receding": (10.0, 20.0),
    "thin_crown": (10.0, 20.0),
}
COVERED_MM = 0.5  # hair at least this thick covers the skin (the hair/skin mask)


@dataclass(frozen=True)
class Hair:
    style: str
    colour: str
    thickness: np.ndarray  # (V,) mm along the skin's normals; 0 where no hair grows
    covered: np.ndarray  # (V,) bool: the scalp's hair/skin mask
    outer: np.ndarray  # (V, 3) the outer surface: skin + thickness x normal
    faces: np.ndarray  # (F', 3) the hair layer: the model's faces that hair covers
    strands: tuple[np.ndarray, np.ndarray]  # flyaway ribbons: vertices, faces
    albedo: np.ndarray  # (3,)
    contrast: float
    whorl: np.ndarray  # (3,) where the strands start (the crown)
    axis: np.ndarray  # (3,) unit: from the head's centre through the whorl
    centre: np.ndarray  # (3,) the head's centre
    phases: np.ndarray  # (3,) of the strand texture

    def colour_at(self, p: np.ndarray) -> np.ndarray:
        """Albedo (N, 3) of hair points `p` (N, 3): stripes across the strands, which
        run from the whorl down the head, and slow changes along them."""
        d = p - self.centre
        a = self.axis
        along = np.arccos(np.clip(d @ a / np.maximum(np.linalg.norm(d, axis=1), 1e-9), -1, 1))
        side = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        side /= np.linalg.norm(side)
        up = np.cross(a, side)
        across = np.arctan2(d @ up, d @ side)  # azimuth about the axis: constant on a strand
        wobble = 0.08 * np.sin(3.0 * along + self.phases[0])  # strands curve a little
        u = across + wobble
        # clumps of strands 1-4 mm wide on a head of about 80 mm radius
        stripes = (
            0.5 * np.sin(60 * u + self.phases[0])
            + 0.3 * np.sin(140 * u + 0.5 * np.sin(9 * along) + self.phases[1])
            + 0.2 * np.sin(330 * u + self.phases[2])
        )
        slow = 0.5 + 0.5 * np.sin(7.0 * along + 2.0 * u + self.phases[1])
        shade = 1.0 + self.contrast * (0.8 * stripes + 0.6 * (slow - 0.5))
        return np.clip(self.albedo[None, :] * shade[:, None], 0, 1).astype(np.float32)


def _smooth(values: np.ndarray, faces: np.ndarray, n_vertices: int, iterations: int) -> np.ndarray:
    """Values (V,) averaged with their mesh neighbours `iterations` times."""
    i = np.concatenate(
        [faces[:, 0], faces[:, 1], faces[:, 2], faces[:, 1], faces[:, 2], faces[:, 0]]
    )
    j = np.concatenate(
        [faces[:, 1], faces[:, 2], faces[:, 0], faces[:, 0], faces[:, 1], faces[:, 2]]
    )
    deg = np.bincount(i, minlength=n_vertices).astype(float)
    v = values.astype(float)
    for _ in range(iterations):
        acc = np.bincount(i, weights=v[j], minlength=n_vertices)
        v = 0.5 * v + 0.5 * acc / np.maximum(deg, 1)
    return v


def _hair_zone(model: MorphableModel, vertices: np.ndarray) -> np.ndarray:
    """(V,) weight of where hair grows: the scalp (not the face nor the ears) above
    a hairline 10 mm over the top of the ears at the sides that falls to the nape at
    the back, rising over 15 mm."""
    ear_top = model.landmarks(vertices)[[0, 16], 1].max() + 10
    z = vertices[:, 2]
    head = ~model.regions["neck"]
    back = np.clip((z[head].mean() - z) / (0.35 * np.ptp(z[head])), 0, 1)
    w = np.clip((vertices[:, 1] - (ear_top - 45.0 * back)) / 15.0, 0, 1)
    w[model.regions["face"] | model.regions["ears"] | model.regions["neck"]] = 0
    return w


def recede(model: MorphableModel, vertices: np.ndarray, t: np.ndarray, mm: float) -> np.ndarray:
    """Thickness t (V,) with the hair within `mm` of the front hairline taken off.
    The front is what lies before the ears (the jaw's top landmarks), so the temples
    recede too; its covered vertices that border skin are the hairline, and every
    covered vertex of the front nearer than `mm` to it (the hairline included) loses
    its hair. The scalp's vertices lie 5-13 mm apart, so 10 mm takes off one to two
    rows of the layer's faces."""
    from scipy.spatial import cKDTree

    faces = model.faces
    covered = t >= COVERED_MM
    front = vertices[:, 2] > model.landmarks(vertices)[[0, 16], 2].mean()
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.concatenate([e, e[:, ::-1]])
    border = e[covered[e[:, 0]] & ~covered[e[:, 1]], 0]
    line = np.unique(border[front[border]])
    if mm <= 0 or not len(line):
        return t
    d, _ = cKDTree(vertices[line]).query(vertices)
    out = t.copy()
    out[covered & front & (d < mm)] = 0.0
    return out


def make_hair(
    model: MorphableModel,
    vertices: np.ndarray,
    style: str,
    colour: str,
    rng: np.random.Generator,
    recede_mm: float = 0.0,
) -> Hair:
    """The hair of a subject whose skin is `vertices` (model space, mm), its
    hairline receded by `recede_mm` at the front and the temples."""
    if style not in HAIR_STYLES:
        raise ValueError(f"hair style must be one of {', '.join(HAIR_STYLES)}, not {style!r}")
    if colour not in HAIR_COLOURS:
        raise ValueError(f"hair colour must be one of {', '.join(HAIR_COLOURS)}, not {colour!r}")
    faces = model.faces
    n = vertex_normals(vertices, faces)
    head = ~model.regions["neck"]
    centre = vertices[head].mean(axis=0)
    top_y = vertices[:, 1].max()
    bare = model.regions["face"] | model.regions["ears"] | model.regions["neck"]
    zone = _smooth(_hair_zone(model, vertices), faces, len(vertices), 3) * ~bare
    lo, hi = THICKNESS[style]
    top = rng.uniform(lo, hi)
    # thicker on top than on the sides (and at the back than above the brow)
    height = np.clip((vertices[:, 1] - centre[1]) / max(top_y - centre[1], 1.0), 0, 1)
    profile = 0.55 + 0.45 * height
    t = top * profile * zone
    if style == "bun":
        # a bun high at the back of the head, up to about 100 mm out
        back = centre + np.array([0.0, 0.45, -1.0]) * (top_y - centre[1])
        d2 = ((vertices - back) ** 2).sum(axis=1)
        t = t + rng.uniform(70.0, 90.0) * np.exp(-d2 / (2 * 28.0**2)) * (zone > 0)
    elif style == "receding":
        # the front of the scalp and the temples have lost their hair
        front = (vertices[:, 2] - centre[2]) / np.ptp(vertices[:, 2])
        keep = np.clip((0.18 - front) / 0.12, 0, 1)
        t = t * _smooth(keep, faces, len(vertices), 2)
    elif style == "thin_crown":
        crown = vertices[np.argmax(vertices[:, 1] - 0.3 * vertices[:, 2])]
        d = np.linalg.norm(vertices - crown, axis=1)
        t = t * np.clip((d - 25.0) / 20.0, 0.0, 1.0)
    # unevenness: the outline of real hair is never a clean curve
    jitter = _smooth(rng.standard_normal(len(vertices)), faces, len(vertices), 1)
    t = np.maximum(t * (1 + 0.12 * jitter), 0.0)
    t[(t < COVERED_MM) | bare] = 0.0
    if recede_mm > 0:  # after every draw: the rest of the hair stays as it was
        t = recede(model, vertices, t, recede_mm)
    covered = t >= COVERED_MM
    outer = vertices + n * t[:, None]
    layer = faces[covered[faces].all(axis=1)]
    whorl = vertices[np.argmax(vertices[:, 1] - 0.4 * vertices[:, 2])]
    axis = (whorl - centre) / np.linalg.norm(whorl - centre)
    albedo, contrast = COLOURS[colour]
    strands = _flyaways(outer, n, layer, t, rng, 250 if style != "crop" else 60)
    return Hair(
        style,
        colour,
        t,
        covered,
        outer,
        layer,
        strands,
        np.asarray(albedo) * rng.uniform(0.85, 1.15),
        contrast,
        whorl,
        axis,
        centre,
        rng.uniform(0, 2 * np.pi, 3),
    )


def _flyaways(
    outer: np.ndarray,
    normals: np.ndarray,
    layer: np.ndarray,
    thickness: np.ndarray,
    rng: np.random.Generator,
    count: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Thin ribbons (0.3 mm wide, 3-15 mm long) standing out of the hair layer at
    random points, leaning outwards: a ragged outline."""
    if not len(layer):
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    area = np.linalg.norm(
        np.cross(outer[layer[:, 1]] - outer[layer[:, 0]], outer[layer[:, 2]] - outer[layer[:, 0]]),
        axis=1,
    )
    pick = rng.choice(len(layer), size=count, p=area / area.sum())
    w = rng.dirichlet(np.ones(3), size=count)
    f = layer[pick]
    root = np.einsum("nk,nkc->nc", w, outer[f])
    nrm = np.einsum("nk,nkc->nc", w, normals[f])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    tang = rng.standard_normal((count, 3))
    tang -= (tang * nrm).sum(axis=1, keepdims=True) * nrm
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    length = rng.uniform(3.0, 15.0, count) * np.clip(
        np.einsum("nk,nk->n", w, thickness[f]) / 10.0, 0.3, 1.5
    )
    direction = 0.6 * nrm + 0.8 * tang
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    tip = root + direction * length[:, None]
    side = np.cross(direction, nrm)
    side /= np.maximum(np.linalg.norm(side, axis=1, keepdims=True), 1e-9)
    half = 0.15 * side
    # starting 0.5 mm inside the layer, so no gap shows at the root
    base = root - 0.5 * nrm
    v = np.stack([base - half, base + half, tip + 0.2 * half, tip - 0.2 * half], axis=1)
    k = 4 * np.arange(count)[:, None]
    quads = np.concatenate([k + [0, 1, 2], k + [0, 2, 3]])
    return v.reshape(-1, 3), quads.astype(np.int64)
