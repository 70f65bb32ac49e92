"""The subject's torso and the textured room around it (world = the subject's model
space, mm)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from headfit.core.render import Scene
from headfit.synth.subject import (
    Material,
    Subject,
    noise_texture,
    room_texture,
)


def loft(rings: list[np.ndarray], cap: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """A tube through rings of n points each (same angular order), capped below."""
    n = len(rings[0])
    v = np.vstack(rings)
    faces = []
    for r in range(len(rings) - 1):
        i0, i1 = r * n, (r + 1) * n
        for k in range(n):
            a, b = i0 + k, i0 + (k + 1) % n
            c, d = i1 + k, i1 + (k + 1) % n
            faces += [[a, c, b], [b, c, d]]
    if cap:
        centre = len(v)
        v = np.vstack([v, rings[-1].mean(axis=0, keepdims=True)])
        i0 = (len(rings) - 1) * n
        faces += [[i0 + k, centre, i0 + (k + 1) % n] for k in range(n)]
    return v, np.array(faces)


def _ellipse(y: float, a: float, b: float, cx: float, cz: float, th: np.ndarray) -> np.ndarray:
    return np.c_[cx + a * np.sin(th), np.full(len(th), y), cz + b * np.cos(th)]


def torso_mesh(subject: Subject) -> tuple[np.ndarray, np.ndarray, float]:
    """Neck, shoulders and upper torso below the head's neck cut (world mm). The tube
    starts on the cut itself, shrunk a little and just below it, so it never pokes
    through the head's own surface."""
    from headfit.models.open_surface import boundary_loops

    v = subject.vertices
    loop = v[max(boundary_loops(subject.model.faces), key=len)]  # the neck cut
    cx, cz = loop[:, 0].mean(), loop[:, 2].mean()
    n = 64
    th = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ang = np.arctan2(loop[:, 0] - cx, loop[:, 2] - cz) % (2 * np.pi)
    order = np.argsort(ang)
    ang, pts = ang[order], loop[order]
    ring = np.stack([np.interp(th, ang, pts[:, k], period=2 * np.pi) for k in range(3)], axis=1)
    centre = np.array([cx, 0.0, cz])

    def shrink(r: np.ndarray, s: float) -> np.ndarray:
        return centre + (r - centre) * [s, 1, s]

    y_cut = float(ring[:, 1].min())
    a = 0.5 * np.ptp(ring[:, 0])
    b = 0.5 * np.ptp(ring[:, 2])
    rings = [shrink(ring - [0, 2, 0], 0.9), shrink(ring - [0, 8, 0], 0.97)]
    for dy, sa, sb, dz in ((40, 1.02, 1.0, 0), (75, 1.6, 1.2, -5)):
        rings.append(_ellipse(y_cut - dy, a * sa, b * sb, cx, cz + dz, th))
    for dy, ea, eb, dz in (
        (95, 150, 100, -10),
        (125, 190, 110, -12),
        (190, 195, 115, -12),
        (440, 180, 110, -10),
    ):
        rings.append(_ellipse(y_cut - dy, ea, eb, cx, cz + dz, th))
    tv, tf = loft(rings)
    return tv, tf, y_cut - 70.0  # collar line


def box_mesh(centre, size) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    b = trimesh.creation.box(extents=size)
    return np.asarray(b.vertices) + np.asarray(centre), np.asarray(b.faces)


@dataclass
class World:
    scene: Scene
    materials: dict[int, Material]
    head_id: int
    torso_id: int
    shoulder_y: float
    hair_id: int | None = None  # the hair layer and its flyaway strands, if any
    strands_id: int | None = None

    @property
    def sitter_ids(self) -> tuple[int, ...]:
        """The geometry that moves with the sitter: head, torso and hair."""
        ids = (self.head_id, self.torso_id, self.hair_id, self.strands_id)
        return tuple(i for i in ids if i is not None)

    def posed(self, R: np.ndarray, t: np.ndarray) -> Scene:
        """The scene with the sitter (head, torso, hair) moved by `x -> R @ x + t` and
        the room where it is; the geometry ids stay."""
        scene = Scene(self.scene.threads)
        for gid, (v, f) in enumerate(self.scene.meshes):
            scene.add(v @ R.T + t if gid in self.sitter_ids else v, f)
        return scene


def build_world(subject: Subject, rng: np.random.Generator, threads: int) -> World:
    scene = Scene(threads)
    materials: dict[int, Material] = {}
    head_id = scene.add(subject.vertices, subject.model.faces)
    tv, tf, shoulder_y = torso_mesh(subject)
    torso_id = scene.add(tv, tf)
    materials[torso_id] = Material(
        rng.uniform(0.15, 0.7, 3),
        noise_texture(rng, 512, (8, 64, 256)),
        mm_per_texel=2.5,  # period 1.28 m, more than the torso's girth
        contrast=0.35,
        stripes=0.25,
        stripe_period_mm=float(rng.uniform(20, 60)),
    )
    # Room: floor, ceiling and four walls (inward normals do not matter for ray casting).
    floor_y, ceil_y, half = -1250.0, 1350.0, 2200.0
    room = [
        ((0, floor_y - 5, 0), (2 * half, 10, 2 * half)),
        ((0, ceil_y + 5, 0), (2 * half, 10, 2 * half)),
    ]
    for sx, sz in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        room.append(
            (
                (sx * (half + 5), (floor_y + ceil_y) / 2, sz * (half + 5)),
                (10 if sx else 2 * half, ceil_y - floor_y, 10 if sz else 2 * half),
            )
        )
    for centre, size in room:
        gid = scene.add(*box_mesh(centre, size))
        materials[gid] = Material(
            rng.uniform(0.35, 0.85, 3),
            room_texture(rng, 1024),
            # Period 4.6 m, more than a wall: a texture that repeats within a wall
            # makes SfM place cameras one period off (duplicate structure).
            mm_per_texel=4.5,
            contrast=0.45,
            stripes=float(rng.uniform(0, 0.2)),
            stripe_period_mm=float(rng.uniform(100, 400)),
        )
    # Furniture-like boxes around the subject, out of the orbit (radius >= 0.9 m).
    for _ in range(7):
        ang = rng.uniform(0, 2 * np.pi)
        r = rng.uniform(1000, 1900)
        size = rng.uniform([250, 300, 250], [700, 1600, 700])
        centre = (r * np.sin(ang), floor_y + size[1] / 2, r * np.cos(ang))
        gid = scene.add(*box_mesh(centre, size))
        materials[gid] = Material(
            rng.uniform(0.1, 0.9, 3),
            room_texture(rng, 512),
            mm_per_texel=3.6,  # period 1.84 m, more than the tallest box
            contrast=0.5,
        )
    hair_id = strands_id = None
    hair = subject.hair_layer
    if hair is not None and len(hair.faces):
        # added last: the room's geometry ids stay what they are without hair
        hair_id = scene.add(hair.outer, hair.faces)
        if len(hair.strands[1]):
            strands_id = scene.add(*hair.strands)
    return World(scene, materials, head_id, torso_id, shoulder_y, hair_id, strands_id)
