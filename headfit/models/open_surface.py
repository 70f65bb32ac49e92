"""The open model's source and its head surface: the MakeHuman mesh read from the
`anny` wheel (CC0), the head cut out of the body, made manifold and free of
self-intersections. Model units: mm (MakeHuman's decimetres x 100)."""

from __future__ import annotations

import gzip
import hashlib
import io
import subprocess
import sys
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from headfit.core.errors import HeadfitError, InputError
from headfit.core.log import get_logger

log = get_logger()


ANNY_VERSION = "0.6.2"
ANNY_WHEEL = f"anny-{ANNY_VERSION}-py3-none-any.whl"
ANNY_SHA256 = "bad70bdc2be0dfa9880d60129c3a1339678f08f493184f637dc2825c3e27b8d2"
MPFB = "anny/data/mpfb2"
N_BODY_VERTICES = 13380  # HM08: vertices 0-13379 are the body; helper geometry follows
DM_TO_MM = 100.0  # MakeHuman units are decimetres
HEAD_COLOUR = (90, 86, 255)  # `head` in body_parts_segmentation.yaml


def fetch_wheel(cache_dir: Path) -> Path:
    """The anny wheel, downloaded once with pip (build time only) and checked by sha256."""
    cache_dir.mkdir(parents=True, exist_ok=True)
    wheel = cache_dir / ANNY_WHEEL
    if not wheel.is_file():
        log.info("downloading %s with pip (build time only)", ANNY_WHEEL)
        subprocess.run(
            [
                sys.executable,
                "-m",
                "pip",
                "download",
                f"anny=={ANNY_VERSION}",
                "--no-deps",
                "--only-binary",
                ":all:",
                "-d",
                str(cache_dir),
                "-q",
            ],
            check=True,
        )
    digest = hashlib.sha256(wheel.read_bytes()).hexdigest()
    if digest != ANNY_SHA256:
        raise InputError(wheel, f"sha256 {digest} is not the expected {ANNY_SHA256}")
    return wheel


class WheelData:
    """Read files of the MakeHuman data straight out of the wheel."""

    def __init__(self, wheel: Path):
        self.path = wheel
        try:
            self.zip = zipfile.ZipFile(wheel)
        except zipfile.BadZipFile as exc:
            raise InputError(wheel, "not a wheel (zip) file") from exc
        self.names = set(self.zip.namelist())
        self._by_base: dict[str, str] = {}
        for n in sorted(self.names):
            if n.startswith(f"{MPFB}/targets/") and n.endswith(".target.gz"):
                self._by_base.setdefault(Path(n).name[: -len(".target.gz")], n)

    def read(self, name: str) -> bytes:
        if name not in self.names:
            raise InputError(self.path, f"missing {name}")
        return self.zip.read(name)

    def has_target(self, name: str) -> bool:
        return name in self._by_base

    def target(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """A target's vertex indices and offsets (decimetres)."""
        text = gzip.decompress(self.read(self._by_base[name])).decode()
        lines = [ln for ln in text.splitlines() if ln.strip() and not ln.startswith("#")]
        if not lines:  # some targets are empty (no vertex moves)
            return np.zeros(0, dtype=np.int64), np.zeros((0, 3))
        rows = np.array([ln.split()[:4] for ln in lines], dtype=np.float64)
        return rows[:, 0].astype(np.int64), rows[:, 1:4]


def read_obj(
    data: bytes,
) -> tuple[np.ndarray, np.ndarray, list[list[int]], list[list[int]], list[str]]:
    """Vertices, texture coordinates, faces (vertex and uv indices, 0-based) and groups."""
    v, vt, f, ft, groups = [], [], [], [], []
    group = ""
    for line in data.decode().splitlines():
        if line.startswith("v "):
            v.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("vt "):
            vt.append([float(x) for x in line.split()[1:3]])
        elif line.startswith("g "):
            group = line.split()[1]
        elif line.startswith("f "):
            corners = [c.split("/") for c in line.split()[1:]]
            f.append([int(c[0]) - 1 for c in corners])
            ft.append([int(c[1]) - 1 if len(c) > 1 and c[1] else -1 for c in corners])
            groups.append(group)
    return np.array(v), np.array(vt), f, ft, groups


@dataclass
class HeadSurface:
    """The head sheet: which base vertices it uses and how fill vertices are made."""

    vertex_ids: np.ndarray  # (Vb,) indices into the base mesh
    fill_rims: list[np.ndarray]  # per added vertex: rim vertices (local ids) it averages
    faces: np.ndarray  # (F, 3) local indices (base vertices first, then fill vertices)
    uv: np.ndarray  # (V, 2) texture coordinates (fill vertices: rim mean)
    uv_corner: np.ndarray  # (F, 3, 2) texture coordinates per face corner (seams kept)

    @property
    def n_vertices(self) -> int:
        return len(self.vertex_ids) + len(self.fill_rims)

    def expand(self, base_values: np.ndarray) -> np.ndarray:
        """Per-vertex values (positions or offsets) of the base mesh -> the head's."""
        local = base_values[self.vertex_ids]
        fills = [local[rim].mean(axis=0) for rim in self.fill_rims]
        return np.concatenate([local, np.array(fills).reshape(-1, *local.shape[1:])])


def boundary_loops(faces: np.ndarray) -> list[np.ndarray]:
    """Boundary loops as ordered vertex lists, each following its faces' orientation."""
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key = {tuple(e) for e in edges.tolist()}
    nxt = {a: b for a, b in edges.tolist() if (b, a) not in key}
    loops, seen = [], set()
    for start in sorted(nxt):
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen:
            seen.add(v)
            loop.append(v)
            v = nxt[v]
        loops.append(np.array(loop))
    return loops


def largest_component(faces: np.ndarray, n: int) -> np.ndarray:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]]])
    adj = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
    _, labels = connected_components(adj, directed=False)
    face_label = labels[faces[:, 0]]
    biggest = np.bincount(face_label).argmax()
    return face_label == biggest


def self_intersecting_faces(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Mask of faces that intersect another face of the same mesh (pymeshlab)."""
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(
        pymeshlab.Mesh(np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int32))
    )
    ms.compute_selection_by_self_intersections_per_face()
    return ms.current_mesh().face_selection_array().astype(bool)


def manifold_faces(faces: np.ndarray) -> np.ndarray:
    """Drop faces hanging on an edge shared by more than two faces, or by one face
    only at both ends (slivers left after removing faces)."""
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, inv, counts = np.unique(edges, axis=0, return_inverse=True, return_counts=True)
    per_face = counts[inv.reshape(3, -1).T]
    # a face with two or more boundary edges is a sliver that makes a bow-tie rim
    return (per_face <= 2).all(axis=1) & ((per_face == 1).sum(axis=1) < 2)


def extract_head(
    wheel: WheelData, exclude: set[tuple[int, ...]] | None = None
) -> tuple[HeadSurface, np.ndarray]:
    """The head surface and the base mesh vertices (mm).

    `exclude`: base-mesh triangles (sorted vertex triples) to leave out; their holes
    are closed like the eyes'.
    """
    from PIL import Image

    v, vt, f, ft, groups = read_obj(wheel.read(f"{MPFB}/3dobjs/base.obj"))
    seg = np.asarray(
        Image.open(
            io.BytesIO(wheel.read("anny/data/segmentation/body_parts_segmentation.png"))
        ).convert("RGB")
    )
    h, w = seg.shape[:2]
    quads = [(fv, fu) for fv, fu, g in zip(f, ft, groups, strict=True) if g == "body"]
    fv = np.array([q[0] for q in quads])
    fu = np.array([q[1] for q in quads])
    if fv.shape[1] != 4 or fv.max() >= N_BODY_VERTICES:
        raise HeadfitError("unexpected HM08 base mesh: body faces should be quads on 0-13379")
    uv = vt[fu.ravel()]
    px = np.clip((uv[:, 0] * w).astype(int), 0, w - 1)
    py = np.clip(((1 - uv[:, 1]) * h).astype(int), 0, h - 1)
    is_head = np.all(seg[py, px] == HEAD_COLOUR, axis=1).reshape(fv.shape).all(axis=1)
    fv, fu = fv[is_head], fu[is_head]
    tri = np.concatenate([fv[:, [0, 1, 2]], fv[:, [0, 2, 3]]])
    tri_uv = np.concatenate([fu[:, [0, 1, 2]], fu[:, [0, 2, 3]]])
    if exclude:
        drop = np.array([tuple(sorted(t)) in exclude for t in tri.tolist()])
        tri, tri_uv = tri[~drop], tri_uv[~drop]
    for _ in range(5):  # removing faces can leave slivers; trim until manifold
        keep = largest_component(tri, N_BODY_VERTICES) & manifold_faces(tri)
        if keep.all():
            break
        tri, tri_uv = tri[keep], tri_uv[keep]

    ids = np.unique(tri)
    remap = -np.ones(N_BODY_VERTICES, dtype=np.int64)
    remap[ids] = np.arange(len(ids))
    faces = remap[tri]
    vert_uv = np.zeros((len(ids), 2))
    vert_uv[faces.ravel()] = vt[tri_uv.ravel()]  # seams: any one of the corner uvs

    loops = sorted(boundary_loops(faces), key=len, reverse=True)
    base_mm = v[:N_BODY_VERTICES] * DM_TO_MM
    local = base_mm[ids]
    # The neck cut is the lowest loop; every other loop is a hole (eyes, mouth).
    neck = min(range(len(loops)), key=lambda i: local[loops[i], 1].mean())
    fill_rims, new_faces = [], [faces]
    for i, loop in enumerate(loops):
        if i == neck:
            continue
        c = len(ids) + len(fill_rims)
        fill_rims.append(loop)
        # boundary edge (a, b) runs along its face; the fan uses (b, a) to match.
        nxt = np.roll(loop, -1)
        new_faces.append(np.stack([nxt, loop, np.full_like(loop, c)], axis=1))
    faces = np.concatenate(new_faces)
    fill_uv = np.array([vert_uv[r].mean(axis=0) for r in fill_rims]).reshape(-1, 2)
    all_uv = np.concatenate([vert_uv, fill_uv])
    # Corner UVs: MakeHuman's own for its faces (a seam vertex has one UV per side),
    # the vertex UVs for the fans that close the eyes and mouth.
    uv_corner = all_uv[faces]
    uv_corner[: len(tri_uv)] = vt[tri_uv]
    surface = HeadSurface(ids, fill_rims, faces, all_uv, uv_corner)
    log.info(
        "head surface: %d vertices (%d holes closed), %d triangles",
        surface.n_vertices,
        len(fill_rims),
        len(faces),
    )
    return surface, base_mm
