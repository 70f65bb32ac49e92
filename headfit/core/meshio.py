"""Mesh files: binary little-endian PLY, written atomically and byte-reproducibly."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from headfit.core import atomic
from headfit.core.errors import InputError


def write_ply(
    path: Path | str,
    vertices: np.ndarray,
    faces: np.ndarray,
    colors: np.ndarray | None = None,
    normals: np.ndarray | None = None,
) -> Path:
    """Vertices (N, 3) float (the caller's frame and unit), faces (F, 3), optional
    uint8 colours (N, 3) and unit normals (N, 3)."""
    path = Path(path)
    v = np.asarray(vertices, dtype="<f4")
    f = np.asarray(faces, dtype="<i4")
    header = [
        "ply",
        "format binary_little_endian 1.0",
        f"element vertex {len(v)}",
        "property float x",
        "property float y",
        "property float z",
    ]
    vdtype = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if normals is not None:
        header += ["property float nx", "property float ny", "property float nz"]
        vdtype += [("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
    if colors is not None:
        header += ["property uchar red", "property uchar green", "property uchar blue"]
        vdtype += [("r", "u1"), ("g", "u1"), ("b", "u1")]
    header += [f"element face {len(f)}", "property list uchar int vertex_indices", "end_header"]
    vrec = np.zeros(len(v), dtype=vdtype)
    vrec["x"], vrec["y"], vrec["z"] = v[:, 0], v[:, 1], v[:, 2]
    if normals is not None:
        n = np.asarray(normals, dtype="<f4")
        vrec["nx"], vrec["ny"], vrec["nz"] = n[:, 0], n[:, 1], n[:, 2]
    if colors is not None:
        c = np.asarray(colors, dtype=np.uint8)
        vrec["r"], vrec["g"], vrec["b"] = c[:, 0], c[:, 1], c[:, 2]
    frec = np.zeros(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    frec["n"] = 3
    frec["i"] = f
    with atomic.atomic_file(path, ".ply") as tmp:
        with tmp.open("wb") as fh:
            fh.write(("\n".join(header) + "\n").encode("ascii"))
            fh.write(vrec.tobytes())
            fh.write(frec.tobytes())
    return path


def read_points(path: Path | str) -> np.ndarray:
    """Vertices (N, 3) float64 of a binary PLY as `write_ply` writes it (a point set
    may be empty, which general mesh readers refuse)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "point file not found")
    data = path.read_bytes()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise InputError(path, "not a PLY file")
    types = {"float": "<f4", "double": "<f8", "uchar": "u1", "int": "<i4"}
    n, fields, in_vertex = 0, [], False
    for line in data[:end].decode("ascii", "replace").splitlines():
        words = line.split()
        if words[:1] == ["format"] and words[1] != "binary_little_endian":
            raise InputError(path, f"PLY format {words[1]}: binary_little_endian expected")
        if words[:1] == ["element"]:
            in_vertex = words[1] == "vertex"
            n = int(words[2]) if in_vertex else n
        elif words[:1] == ["property"] and in_vertex:
            if words[1] not in types:
                raise InputError(path, f"vertex property type {words[1]} not supported")
            fields.append((words[2], types[words[1]]))
    rec = np.frombuffer(data, dtype=fields, count=n, offset=end + len(b"end_header\n"))
    return np.stack([rec["x"], rec["y"], rec["z"]], axis=1).astype(np.float64)


def read_mesh(path: Path | str) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (N, 3) float64 and triangle faces (F, 3) of a PLY/OBJ/STL file."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "mesh file not found")
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for bad files
        raise InputError(path, f"not a readable mesh ({exc})") from exc
    if len(mesh.vertices) == 0:
        raise InputError(path, "mesh has no vertices")
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    if not np.isfinite(verts).all():
        # a corrupt file: nearest-point searches and renders over it would fail far
        # from here, or silently skip the bad points
        bad = int((~np.isfinite(verts).all(axis=1)).sum())
        raise InputError(path, f"{bad} of {len(verts)} vertices are not finite numbers")
    return verts, np.asarray(mesh.faces, dtype=np.int64)
