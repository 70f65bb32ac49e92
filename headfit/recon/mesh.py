"""The generic reconstruction G: `mesh_raw.ply` filtered with pymeshlab (the paper's 3.2).

Keep the largest connected component (head, neck and torso are always the
largest) with the patches that come within a few median edges of it (the top of
the head, seen only at grazing angles, often comes out as such patches), remove
faces with an edge longer than `max_edge_factor` times the median edge (TSDF
bridges over holes and stray sheets), keep those components again (the removal
can split them), close small holes, smooth (`smooth_iterations` Laplacian steps).
SfM space in, SfM space out.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from headfit.core.atomic import write_json
from headfit.core.errors import HeadfitError, InputError
from headfit.core.log import get_logger
from headfit.core.meshio import read_mesh, write_ply

log = get_logger()


@dataclass(frozen=True)
class MeshConfig:
    """Options of the mesh stage (config section `mesh`)."""

    max_edge_factor: float = 4.0
    smooth_iterations: int = 5
    max_hole_edges: int = 60  # close holes with at most this many boundary edges (0: off)
    # also keep components within this many median edges of the largest (0: the
    # largest only, as in the paper) when they have at least `min_patch_faces` faces
    patch_gap_edges: float = 4.0
    min_patch_faces: int = 10
    min_faces: int = 2000  # a G with fewer faces is an error, not a head

    def __post_init__(self) -> None:
        if self.max_edge_factor <= 1 or self.smooth_iterations < 0 or self.min_faces < 1:
            raise HeadfitError("mesh: max_edge_factor > 1, smooth_iterations >= 0, min_faces >= 1")


def head_components(
    vertices: np.ndarray, faces: np.ndarray, max_gap: float, min_faces: int
) -> np.ndarray:
    """Mask (F,) of the faces to keep: the largest connected component, and the
    smaller ones of at least `min_faces` faces that come within `max_gap` (the
    vertices' unit) of it. The top of a head, seen only at grazing angles, often
    comes out of the TSDF as patches a few mm off the main surface; floaters in the
    room are far from it."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]]])
    n = len(vertices)
    _, label = connected_components(
        coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)), directed=False
    )
    face_label = label[faces[:, 0]]
    count = np.bincount(face_label)
    # ties broken by the lowest label, so the choice does not depend on anything else
    main = int(np.argmax(count))
    keep = face_label == main
    if max_gap <= 0:
        return keep
    tree = cKDTree(vertices[np.unique(faces[keep])])
    for c in np.nonzero(count >= min_faces)[0]:
        if c == main:
            continue
        sel = face_label == c
        d, _ = tree.query(vertices[np.unique(faces[sel])], k=1, distance_upper_bound=max_gap)
        if np.isfinite(d).any():
            keep |= sel
    return keep


def _keep_head(ms, max_gap: float, min_faces: int) -> None:
    """Replace the current mesh by its head components (`head_components`)."""
    import pymeshlab

    m = ms.current_mesh()
    v, f = m.vertex_matrix(), m.face_matrix()
    keep = head_components(v, f, max_gap, min_faces)
    if keep.all():
        return
    used, f_new = np.unique(f[keep], return_inverse=True)
    ms.clear()
    ms.add_mesh(pymeshlab.Mesh(v[used], f_new.reshape(-1, 3).astype(np.int32)))


def median_edge(vertices: np.ndarray, faces: np.ndarray) -> float:
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    return float(np.median(np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1)))


def filter_mesh(vertices: np.ndarray, faces: np.ndarray, cfg: MeshConfig):
    """(vertices, faces, stats) of G from a raw mesh (any frame and unit).

    Order: head components, long edges, head components again, small holes,
    smoothing."""
    import pymeshlab

    if len(faces) == 0:
        raise HeadfitError("the raw mesh has no faces")
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int32)))
    ms.meshing_remove_duplicate_vertices()
    med = median_edge(ms.current_mesh().vertex_matrix(), ms.current_mesh().face_matrix())
    gap = cfg.patch_gap_edges * med
    _keep_head(ms, gap, cfg.min_patch_faces)
    m = ms.current_mesh()
    med = median_edge(m.vertex_matrix(), m.face_matrix())
    ms.compute_selection_by_edge_length(threshold=float(cfg.max_edge_factor * med))
    n_long = ms.current_mesh().selected_face_number()
    ms.meshing_remove_selected_faces()
    ms.meshing_remove_unreferenced_vertices()
    if ms.current_mesh().face_number() == 0:
        raise HeadfitError("no face left after removing long edges")
    _keep_head(ms, gap, cfg.min_patch_faces)
    if cfg.max_hole_edges:
        # Small holes are where no depth map agreed (shadows, grazing views), not
        # openings of the head; the torso's cut and the neck stay open (larger).
        ms.meshing_repair_non_manifold_edges()
        try:
            ms.meshing_close_holes(maxholesize=cfg.max_hole_edges, newfaceselected=False)
        except pymeshlab.PyMeshLabException as exc:
            log.warning("mesh: could not close holes (%s)", exc)
    if cfg.smooth_iterations:
        ms.apply_coord_laplacian_smoothing(
            stepsmoothnum=cfg.smooth_iterations, cotangentweight=False
        )
    m = ms.current_mesh()
    stats = {
        "input_faces": int(len(faces)),
        "median_edge": med,
        "long_edge_faces_removed": int(n_long),
        "faces": int(m.face_number()),
        "vertices": int(m.vertex_number()),
    }
    return m.vertex_matrix().copy(), m.face_matrix().copy(), stats


def run(
    mesh_raw: Path | str,
    out: Path | str,
    cfg: MeshConfig,
    sfm_dir: Path | str | None = None,
    frames_meta: Path | str | None = None,
    ground_truth: Path | str | None = None,
) -> dict[str, Any]:
    """Write G (`mesh/G.ply`) and `mesh/summary.json`."""
    mesh_raw, out = Path(mesh_raw), Path(out)
    v, f = read_mesh(mesh_raw)
    try:
        gv, gf, stats = filter_mesh(v, f, cfg)
    except HeadfitError as exc:
        raise InputError(mesh_raw, str(exc)) from exc
    if len(gf) < cfg.min_faces:
        raise InputError(
            mesh_raw,
            f"G has {len(gf)} faces after filtering (min_faces {cfg.min_faces}): "
            "the reconstruction is empty or tiny",
        )
    write_ply(out, gv, gf)
    summary: dict[str, Any] = {**stats, "config": asdict(cfg)}
    if ground_truth and sfm_dir and frames_meta:
        from headfit.core.atomic import read_json
        from headfit.core.cameras import load_model
        from headfit.recon.truth import reconstruction_poses, surface_errors, truth_similarity

        sim = truth_similarity(
            reconstruction_poses(load_model(sfm_dir)), read_json(frames_meta), ground_truth
        )
        summary["truth"] = surface_errors(gv, gf, sim, ground_truth)
    write_json(out.parent / "summary.json", summary)
    log.info(
        "mesh: G has %d faces (%d long-edge faces removed)",
        len(gf),
        stats["long_edge_faces_removed"],
    )
    return summary
