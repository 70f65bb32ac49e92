"""Loaders for licensed head models into `MorphableModel` (mm, orthonormal U,
variances). None of these models can ship; users who have them point headfit at
their files.

| format | files | units | scalp |
| --- | --- | --- | --- |
| UHM | pickle (`Mean`, `Eigenvectors`, `EigenValues`, `Trilist`) + `68_land_idxs.pkl` | not mm: give `unit_mm` | yes |
| FLAME | `generic_model.pkl` (chumpy pickle) + `flame_static_embedding.pkl` [+ `FLAME_masks.pkl`] | metres | yes (no jawline landmarks in the static embedding) |
| LYHM | `.mat` (`shp.mu`, `shp.eigVec`, `shp.eigVal`, `tri.faces`, 1-based) + landmark JSON | mm | yes |
| BFM 2009 | `01_MorphableModel.mat` (`shapeMU`, `shapePC`, `shapeEV` as sd, `tl`, 1-based) + landmark JSON | micrometres | no (face only) |
| BFM 2017 | `.h5` (`shape/model/{mean,pcaBasis,pcaVariance}`, `shape/representer/cells`) + landmark JSON | mm | no for the face model; the full-head variant has the back of the head |

A landmark JSON is a list of 68 vertex indices in iBUG order (`null` where the
model has no such point). Every loader raises `InputError` naming the file and
the key that is missing or malformed.
"""

from __future__ import annotations

import json
import pickle
from pathlib import Path
from typing import Any

import numpy as np

from headfit.core.errors import InputError
from headfit.models.model import N_LANDMARKS, MorphableModel

FORMATS = ("uhm", "flame", "lyhm", "bfm2009", "bfm2017")


# -- shared conversion -------------------------------------------------------------------
def orthonormal_basis(basis_sd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """U (3V, K) orthonormal and variances (K,) from a basis whose columns are
    scaled to one standard deviation each (`S = mean + basis_sd @ z`, z ~ N(0, I))."""
    U, s, _ = np.linalg.svd(basis_sd, full_matrices=False)
    keep = s > s.max() * 1e-9
    U, s = U[:, keep], s[keep]
    U = U * np.sign(U[np.abs(U).argmax(axis=0), np.arange(U.shape[1])])
    return U, s**2


def from_eigen(eigvecs: np.ndarray, variances: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Use eigenvectors directly when orthonormal; otherwise re-orthonormalise."""
    gram = eigvecs.T @ eigvecs
    if np.allclose(gram, np.eye(gram.shape[0]), atol=1e-4):
        return eigvecs, variances
    return orthonormal_basis(eigvecs * np.sqrt(variances)[None, :])


def vertex_landmarks(
    vertex_ids: list[int | None], faces: np.ndarray, source: Path
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(face ids, barycentric weights, valid mask) for landmarks given as vertex ids."""
    if len(vertex_ids) != N_LANDMARKS:
        raise InputError(
            source, f"expected {N_LANDMARKS} landmark vertex indices, got {len(vertex_ids)}"
        )
    n_vertices = int(faces.max()) + 1
    face_of = np.full(n_vertices, -1, dtype=np.int64)
    corner_of = np.zeros(n_vertices, dtype=np.int64)
    for corner in range(3):  # any one face that uses the vertex
        unset = face_of[faces[:, corner]] < 0
        face_of[faces[unset, corner]] = np.nonzero(unset)[0]
        corner_of[faces[unset, corner]] = corner
    fid = np.zeros(N_LANDMARKS, dtype=np.int64)
    bary = np.zeros((N_LANDMARKS, 3))
    valid = np.zeros(N_LANDMARKS, dtype=bool)
    for i, v in enumerate(vertex_ids):
        if v is None:
            bary[i, 0] = 1.0
            continue
        if not 0 <= int(v) < n_vertices or face_of[int(v)] < 0:
            raise InputError(source, f"landmark {i}: vertex {v} is not on the mesh")
        fid[i] = face_of[int(v)]
        bary[i, corner_of[int(v)]] = 1.0
        valid[i] = True
    return fid, bary, valid


def read_landmark_json(path: Path | str) -> list[int | None]:
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "landmark file not found")
    try:
        data = json.loads(path.read_text())
    except ValueError as exc:
        raise InputError(path, f"not JSON ({exc})") from exc
    if isinstance(data, dict):
        data = data.get("landmarks", data.get("vertex_ids"))
    if not isinstance(data, list) or not all(v is None or isinstance(v, int) for v in data):
        raise InputError(path, "expected a list of 68 vertex indices (or null)")
    return data


def geometric_regions(
    mean: np.ndarray, landmarks: np.ndarray, valid: np.ndarray, has_scalp: bool
) -> dict[str, np.ndarray]:
    """Regions for models that do not carry them (model frame: y up, +z face).

    face: in front of the outer eye corners' coronal plane minus 20 mm and below a
    hairline one brow-to-subnasale distance above the brows; neck: below the
    menton; scalp_top: above the brows + 30 mm and not face (empty for face-only
    models); ears: not defined (empty).
    """
    y, z = mean[:, 1], mean[:, 2]
    brow_y = landmarks[17:27, 1].max() if valid[17:27].all() else landmarks[valid, 1].max()
    sub_y = landmarks[33, 1] if valid[33] else brow_y - 50.0
    menton_y = landmarks[8, 1] if valid[8] else landmarks[valid, 1].min() - 20.0
    eye_z = landmarks[[36, 45], 2].mean() if valid[[36, 45]].all() else landmarks[valid, 2].mean()
    hair_y = brow_y + (brow_y - sub_y)
    neck = y < menton_y
    face = (z > eye_z - 20.0) & (y <= hair_y) & ~neck
    scalp = (y > brow_y + 30.0) & ~face if has_scalp else np.zeros(len(mean), dtype=bool)
    return {"face": face, "scalp_top": scalp, "ears": np.zeros(len(mean), dtype=bool), "neck": neck}


def _require(d: Any, key: str, source: Path) -> Any:
    try:
        return d[key]
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise InputError(source, f"missing key {key!r}") from exc


def _array(d: Any, key: str, source: Path, ndim: int | None = None) -> np.ndarray:
    value = _require(d, key, source)
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(source, f"key {key!r} is not numeric") from exc
    if ndim is not None and arr.ndim != ndim:
        arr = arr.squeeze()
        if arr.ndim != ndim:
            raise InputError(source, f"key {key!r}: expected {ndim}-D array, got shape {arr.shape}")
    return arr


def _finish(
    source: Path,
    name: str,
    mean_mm: np.ndarray,
    U: np.ndarray,
    var: np.ndarray,
    faces: np.ndarray,
    lm: list[int | None],
    has_scalp: bool,
    licence: str,
    regions: dict[str, np.ndarray] | None = None,
    lm_faces: np.ndarray | None = None,
    lm_bary: np.ndarray | None = None,
    lm_valid: np.ndarray | None = None,
    extra: dict | None = None,
) -> MorphableModel:
    V = mean_mm.shape[0]
    if U.shape[0] != 3 * V:
        raise InputError(source, f"basis has {U.shape[0]} rows, expected 3 x {V} vertices")
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.min() < 0 or faces.max() >= V:
        raise InputError(source, f"faces: expected (F, 3) indices into {V} vertices")
    if lm_faces is None:
        lm_faces, lm_bary, lm_valid = vertex_landmarks(lm, faces, source)
    lm_pts = np.einsum("lk,lkc->lc", lm_bary, mean_mm[faces[lm_faces]])
    if regions is None:
        regions = geometric_regions(mean_mm, lm_pts, lm_valid, has_scalp)
    prov = {"format": name, "source": str(source), "has_scalp": has_scalp} | (extra or {})
    return MorphableModel(
        mean=mean_mm,
        U=U,
        eigenvalues=var,
        faces=faces.astype(np.int64),
        landmark_faces=lm_faces,
        landmark_bary=lm_bary,
        regions=regions,
        name=name,
        licence=licence,
        provenance=prov,
        landmark_valid=lm_valid,
    )


# -- UHM ----------------------------------------------------------------------------------
def load_uhm(path: Path | str, landmarks: Path | str, unit_mm: float) -> MorphableModel:
    """Universal Head Model pickle. `unit_mm`: millimetres per UHM unit (required;
    UHM is not in mm, and published code rescales it)."""
    path = Path(path)
    d = _load_pickle(path)
    mean = _array(d, "Mean", path).reshape(-1, 3) * unit_mm
    vecs = _array(d, "Eigenvectors", path, ndim=2) * 1.0
    var = _array(d, "EigenValues", path).ravel() * unit_mm**2
    if vecs.shape[0] != mean.size:
        raise InputError(
            path, f"Eigenvectors has {vecs.shape[0]} rows, Mean has {mean.size} values"
        )
    if var.shape[0] != vecs.shape[1]:
        raise InputError(
            path, f"EigenValues has {var.shape[0]} values for {vecs.shape[1]} Eigenvectors"
        )
    faces = _array(d, "Trilist", path, ndim=2).astype(np.int64)
    lm_path = Path(landmarks)
    lm_raw = _load_pickle(lm_path)
    lm = np.asarray(lm_raw).ravel().astype(int).tolist()
    U, var = from_eigen(vecs, var)
    return _finish(
        path,
        "uhm",
        mean,
        U,
        var,
        faces,
        lm,
        True,
        "UHM licence (Imperial College)",
        extra={"unit_mm": unit_mm, "landmarks": str(lm_path)},
    )


def _load_pickle(path: Path) -> Any:
    if not path.is_file():
        raise InputError(path, "file not found")
    try:
        with path.open("rb") as fh:
            return _NoChumpyUnpickler(fh, encoding="latin1").load()
    except (pickle.UnpicklingError, EOFError, AttributeError, ImportError, ValueError) as exc:
        raise InputError(path, f"not a readable pickle ({exc})") from exc


# -- FLAME --------------------------------------------------------------------------------
class _ChumpyArray:
    """Stands in for `chumpy.ch.Ch` while unpickling: keeps the state, whose `x` is
    the array (chumpy pickles its objects' `__dict__`)."""

    def __setstate__(self, state: dict) -> None:
        self.state = state

    def __array__(self, dtype=None, copy=None):
        x = np.asarray(self.state["x"])
        return x.astype(dtype) if dtype is not None else x


class _NoChumpyUnpickler(pickle.Unpickler):
    """Unpickle FLAME/SMPL-family files without chumpy installed. Only numpy,
    scipy.sparse and chumpy's array classes are allowed (no arbitrary code)."""

    def find_class(self, module: str, name: str):
        if module.startswith("chumpy"):
            return _ChumpyArray
        if module.startswith(("numpy", "scipy.sparse")) or (module, name) in {
            ("builtins", "object"),
            ("copy_reg", "_reconstructor"),
            ("copyreg", "_reconstructor"),
            ("__builtin__", "object"),
            ("copyreg", "__newobj__"),
            ("collections", "OrderedDict"),
            ("_codecs", "encode"),
            ("builtins", "set"),
            ("__builtin__", "set"),
        }:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"refusing to load {module}.{name}")


def load_flame(
    path: Path | str, embedding: Path | str, masks: Path | str | None = None, n_shape: int = 300
) -> MorphableModel:
    """FLAME `generic_model.pkl` (metres; identity `shapedirs` pre-scaled to one sd)."""
    path = Path(path)
    d = _load_pickle(path)
    v_template = _array(d, "v_template", path, ndim=2) * 1000.0
    shapedirs = _array(d, "shapedirs", path, ndim=3)
    if shapedirs.shape[:2] != v_template.shape:
        raise InputError(
            path, f"shapedirs {shapedirs.shape} does not match v_template {v_template.shape}"
        )
    basis = shapedirs[:, :, :n_shape].reshape(-1, min(n_shape, shapedirs.shape[2])) * 1000.0
    U, var = orthonormal_basis(basis)
    faces = _array(d, "f", path, ndim=2).astype(np.int64)
    emb_path = Path(embedding)
    emb = _load_pickle(emb_path)
    lmk_face = _array(emb, "lmk_face_idx", emb_path).ravel().astype(np.int64)
    lmk_b = _array(emb, "lmk_b_coords", emb_path, ndim=2)
    n = len(lmk_face)
    if n not in (51, 68) or lmk_b.shape != (n, 3):
        raise InputError(emb_path, f"expected 51 or 68 landmarks with barycentric coords, got {n}")
    fid = np.zeros(N_LANDMARKS, dtype=np.int64)
    bary = np.tile([1.0, 0.0, 0.0], (N_LANDMARKS, 1))
    valid = np.zeros(N_LANDMARKS, dtype=bool)
    first = N_LANDMARKS - n  # 51 points are iBUG 17-67 (no jawline)
    fid[first:], bary[first:], valid[first:] = lmk_face, lmk_b, True
    regions = None
    if masks is not None:
        mpath = Path(masks)
        m = _load_pickle(mpath)
        V = len(v_template)

        def mask(*keys: str) -> np.ndarray:
            out = np.zeros(V, dtype=bool)
            for k in keys:
                out[np.asarray(_require(m, k, mpath), dtype=np.int64)] = True
            return out

        regions = {
            "face": mask("face"),
            "scalp_top": mask("scalp"),
            "ears": mask("left_ear", "right_ear"),
            "neck": mask("neck"),
        }
    return _finish(
        path,
        "flame",
        v_template,
        U,
        var,
        faces,
        [],
        True,
        "FLAME licence (MPI-IS)",
        regions=regions,
        lm_faces=fid,
        lm_bary=bary,
        lm_valid=valid,
        extra={"n_shape": int(U.shape[1]), "embedding": str(emb_path)},
    )


# -- LYHM and BFM ---------------------------------------------------------------------------
def _loadmat(path: Path) -> dict:
    from scipy.io import loadmat

    if not path.is_file():
        raise InputError(path, "file not found")
    try:
        return loadmat(str(path), squeeze_me=True, struct_as_record=False)
    except (ValueError, OSError, NotImplementedError) as exc:
        raise InputError(path, f"not a readable .mat file ({exc})") from exc


def _field(struct: Any, key: str, source: Path) -> Any:
    if hasattr(struct, key):
        return getattr(struct, key)
    raise InputError(source, f"missing key {key!r}")


def load_lyhm(path: Path | str, landmarks: Path | str, unit_mm: float = 1.0) -> MorphableModel:
    path = Path(path)
    d = _loadmat(path)
    shp = _require(d, "shp", path)
    tri = _require(d, "tri", path)
    mean = np.asarray(_field(shp, "mu", path), dtype=np.float64).reshape(-1, 3) * unit_mm
    vecs = np.asarray(_field(shp, "eigVec", path), dtype=np.float64)
    var = np.asarray(_field(shp, "eigVal", path), dtype=np.float64).ravel() * unit_mm**2
    if vecs.ndim != 2 or vecs.shape[0] != mean.size:
        raise InputError(path, f"shp.eigVec: expected ({mean.size}, K), got {vecs.shape}")
    faces = np.asarray(_field(tri, "faces", path), dtype=np.int64) - 1
    U, var = from_eigen(vecs, var)
    return _finish(
        path,
        "lyhm",
        mean,
        U,
        var,
        faces,
        read_landmark_json(landmarks),
        True,
        "LYHM licence (University of York)",
        extra={"unit_mm": unit_mm},
    )


def load_bfm2009(path: Path | str, landmarks: Path | str, unit_mm: float = 1e-3) -> MorphableModel:
    """BFM 2009 (`shapeEV` are standard deviations; coordinates in micrometres)."""
    path = Path(path)
    d = _loadmat(path)
    mean = _array(d, "shapeMU", path).reshape(-1, 3) * unit_mm
    pcs = _array(d, "shapePC", path, ndim=2)
    sd = _array(d, "shapeEV", path).ravel() * unit_mm
    if pcs.shape != (mean.size, sd.size):
        raise InputError(path, f"shapePC: expected ({mean.size}, {sd.size}), got {pcs.shape}")
    faces = _array(d, "tl", path, ndim=2).astype(np.int64) - 1
    U, var = from_eigen(pcs, sd**2)
    return _finish(
        path,
        "bfm2009",
        mean,
        U,
        var,
        faces,
        read_landmark_json(landmarks),
        False,
        "BFM licence (University of Basel)",
        extra={"unit_mm": unit_mm},
    )


def load_bfm2017(path: Path | str, landmarks: Path | str, unit_mm: float = 1.0) -> MorphableModel:
    import h5py

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file not found")
    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise InputError(path, f"not a readable HDF5 file ({exc})") from exc
    with f:

        def get(key: str) -> np.ndarray:
            if key not in f:
                raise InputError(path, f"missing key {key!r}")
            return np.asarray(f[key], dtype=np.float64)

        mean = get("shape/model/mean").reshape(-1, 3) * unit_mm
        basis = get("shape/model/pcaBasis")
        var = get("shape/model/pcaVariance").ravel() * unit_mm**2
        cells = get("shape/representer/cells").astype(np.int64)
    if basis.shape != (mean.size, var.size):
        raise InputError(
            path, f"shape/model/pcaBasis: expected ({mean.size}, {var.size}), got {basis.shape}"
        )
    faces = cells.T if cells.shape[0] == 3 and cells.shape[1] != 3 else cells
    U, var = from_eigen(basis, var)
    return _finish(
        path,
        "bfm2017",
        mean,
        U,
        var,
        faces,
        read_landmark_json(landmarks),
        False,
        "BFM licence (University of Basel)",
        extra={"unit_mm": unit_mm},
    )


def load_any(fmt: str, path: Path | str, **kw: Any) -> MorphableModel:
    loaders = {
        "uhm": load_uhm,
        "flame": load_flame,
        "lyhm": load_lyhm,
        "bfm2009": load_bfm2009,
        "bfm2017": load_bfm2017,
    }
    if fmt not in loaders:
        raise InputError(path, f"unknown model format {fmt!r} (known: {', '.join(FORMATS)})")
    return loaders[fmt](path, **kw)
