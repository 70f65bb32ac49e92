"""The morphable model every stage works with: `S(alpha) = mean + U @ alpha`.

All loaders (the open model, UHM, FLAME, LYHM, BFM) convert to this one form:

- `mean`: (V, 3) float, model space, millimetres (y up, +z out of the face).
- `U`: (3V, K) float with orthonormal columns, rows ordered x0, y0, z0, x1, ...
- `eigenvalues`: (K,) variances of alpha, in mm^2 (so alpha is in mm, and
  `alpha / sqrt(eigenvalues)` is in standard deviations).
- `faces`: (F, 3) int vertex indices, counter-clockwise seen from outside.
- landmarks: 68 iBUG points, each a face index plus barycentric weights
  (a vertex landmark is a face with weights (1, 0, 0)).
- `regions`: boolean vertex masks `face`, `scalp_top`, `ears`, `neck`.
"""

from __future__ import annotations

import io
import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from headfit.core.errors import InputError

REGION_NAMES = ("face", "scalp_top", "ears", "neck")
N_LANDMARKS = 68
JAWLINE = np.arange(0, 17)  # iBUG 0-16: contour points, valid only near frontal views
NON_JAWLINE = np.arange(17, 68)
# Indices into the 68 iBUG points used throughout (0-based).
LEFT_EYE_OUTER, RIGHT_EYE_OUTER = 36, 45  # image-left and image-right outer corners
MENTON = 8


@dataclass
class MorphableModel:
    """A linear shape model of the head (see the module docstring for units)."""

    mean: np.ndarray  # (V, 3) mm, model space
    U: np.ndarray  # (3V, K) orthonormal columns
    eigenvalues: np.ndarray  # (K,) mm^2
    faces: np.ndarray  # (F, 3) int
    landmark_faces: np.ndarray  # (68,) int: face of each landmark
    landmark_bary: np.ndarray  # (68, 3) barycentric weights in that face
    regions: dict[str, np.ndarray]  # name -> (V,) bool
    name: str = "model"
    licence: str = ""
    provenance: dict[str, Any] = field(default_factory=dict)
    uv: np.ndarray | None = None  # (V, 2) texture coordinates in [0, 1], if any
    # (F, 3, 2) texture coordinates per face corner (a UV layout with seams), if any
    uv_corner: np.ndarray | None = None
    # Landmarks a model does not define (FLAME's static embedding has no jawline).
    landmark_valid: np.ndarray | None = None  # (68,) bool; None: all valid

    def __post_init__(self) -> None:
        self.mean = np.asarray(self.mean, dtype=np.float64)
        self.U = np.asarray(self.U, dtype=np.float64)
        self.eigenvalues = np.asarray(self.eigenvalues, dtype=np.float64)
        self.faces = np.asarray(self.faces, dtype=np.int64)
        self.landmark_faces = np.asarray(self.landmark_faces, dtype=np.int64)
        self.landmark_bary = np.asarray(self.landmark_bary, dtype=np.float64)
        self.regions = {k: np.asarray(v, dtype=bool) for k, v in self.regions.items()}
        if self.landmark_valid is None:
            self.landmark_valid = np.ones(N_LANDMARKS, dtype=bool)
        self.landmark_valid = np.asarray(self.landmark_valid, dtype=bool)
        self.validate()

    # -- shape -----------------------------------------------------------------
    @property
    def n_vertices(self) -> int:
        return int(self.mean.shape[0])

    @property
    def n_components(self) -> int:
        return int(self.U.shape[1])

    def shape(self, alpha: np.ndarray | None = None) -> np.ndarray:
        """S(alpha) as (V, 3) mm in model space; alpha (K,) or shorter (rest zero)."""
        if alpha is None:
            return self.mean.copy()
        alpha = np.asarray(alpha, dtype=np.float64)
        k = alpha.shape[0]
        if k > self.n_components:
            raise ValueError(f"alpha has {k} entries, model has {self.n_components} components")
        return self.mean + (self.U[:, :k] @ alpha).reshape(-1, 3)

    def alpha_from_sd(self, sd: np.ndarray) -> np.ndarray:
        """Coefficients (mm) from values in standard deviations."""
        sd = np.asarray(sd, dtype=np.float64)
        return sd * np.sqrt(self.eigenvalues[: sd.shape[0]])

    def sample_alpha(
        self, seed: int, sd: float = 1.0, n_components: int | None = None
    ) -> np.ndarray:
        """A shape drawn from the Gaussian prior (scaled by `sd`), reproducible by seed."""
        k = self.n_components if n_components is None else n_components
        rng = np.random.default_rng(seed)
        alpha = np.zeros(self.n_components)
        alpha[:k] = rng.standard_normal(k) * sd * np.sqrt(self.eigenvalues[:k])
        return alpha

    # -- landmarks and regions ---------------------------------------------------
    def landmarks(self, vertices: np.ndarray | None = None) -> np.ndarray:
        """The 68 landmarks (68, 3) on `vertices` (default: the mean), same frame/unit."""
        v = self.mean if vertices is None else vertices
        tri = v[self.faces[self.landmark_faces]]  # (68, 3, 3)
        return np.einsum("lk,lkc->lc", self.landmark_bary, tri)

    def landmark_basis(self) -> tuple[np.ndarray, np.ndarray]:
        """Landmarks as a linear function of alpha: mean (68, 3) and U rows (68*3, K)."""
        rows = np.zeros((N_LANDMARKS * 3, self.n_components))
        mean = self.landmarks()
        U3 = self.U.reshape(self.n_vertices, 3, self.n_components)
        for i, (f, w) in enumerate(zip(self.landmark_faces, self.landmark_bary, strict=True)):
            rows[3 * i : 3 * i + 3] = np.einsum("k,kcj->cj", w, U3[self.faces[f]])
        return mean, rows

    def region_faces(self, region: str) -> np.ndarray:
        """Indices of faces whose three vertices all lie in `region`."""
        mask = self.regions[region]
        return np.nonzero(mask[self.faces].all(axis=1))[0]

    def submesh(
        self, region: str, vertices: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(vertices, faces) of one region, re-indexed; vertices in the input's frame."""
        v = self.mean if vertices is None else vertices
        f = self.faces[self.region_faces(region)]
        used = np.unique(f)
        remap = -np.ones(self.n_vertices, dtype=np.int64)
        remap[used] = np.arange(used.size)
        return v[used], remap[f]

    # -- checks and I/O -----------------------------------------------------------
    def validate(self, source: str | Path = "model") -> None:
        """Check shapes and invariants; raise `InputError` naming `source` and the key."""
        v = self.mean.shape[0]

        def bad(key: str, why: str) -> InputError:
            return InputError(source, f"{key}: {why}")

        if self.mean.ndim != 2 or self.mean.shape[1] != 3:
            raise bad("mean", f"expected (V, 3), got {self.mean.shape}")
        if self.U.ndim != 2 or self.U.shape[0] != 3 * v:
            raise bad("U", f"expected (3V={3 * v}, K), got {self.U.shape}")
        if self.eigenvalues.shape != (self.U.shape[1],):
            raise bad("eigenvalues", f"expected ({self.U.shape[1]},), got {self.eigenvalues.shape}")
        if np.any(self.eigenvalues <= 0) or not np.all(np.isfinite(self.eigenvalues)):
            raise bad("eigenvalues", "must be finite and positive (variances)")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3:
            raise bad("faces", f"expected (F, 3), got {self.faces.shape}")
        if self.faces.size and (self.faces.min() < 0 or self.faces.max() >= v):
            raise bad("faces", f"vertex index out of range 0..{v - 1}")
        if self.landmark_faces.shape != (N_LANDMARKS,) or self.landmark_bary.shape != (
            N_LANDMARKS,
            3,
        ):
            raise bad("landmarks", f"expected {N_LANDMARKS} landmarks with barycentric weights")
        if self.landmark_faces.min() < 0 or self.landmark_faces.max() >= len(self.faces):
            raise bad("landmarks", "face index out of range")
        if self.landmark_valid.shape != (N_LANDMARKS,):
            raise bad(
                "landmark_valid", f"expected ({N_LANDMARKS},), got {self.landmark_valid.shape}"
            )
        for name, mask in self.regions.items():
            if mask.shape != (v,):
                raise bad(f"regions/{name}", f"expected ({v},) mask, got {mask.shape}")
        if not np.all(np.isfinite(self.mean)) or not np.all(np.isfinite(self.U)):
            raise bad("mean/U", "non-finite values")

    def save(self, path: Path | str) -> Path:
        """Write as a byte-reproducible NPZ (fixed zip timestamps, float32 arrays)."""
        from headfit.core import atomic

        arrays: dict[str, np.ndarray] = {
            "mean": self.mean.astype(np.float32),
            "U": self.U.astype(np.float32),
            "eigenvalues": self.eigenvalues.astype(np.float64),
            "faces": self.faces.astype(np.int32),
            "landmark_faces": self.landmark_faces.astype(np.int32),
            "landmark_bary": self.landmark_bary.astype(np.float32),
        }
        arrays["landmark_valid"] = self.landmark_valid.astype(np.uint8)
        for name, mask in self.regions.items():
            arrays[f"region_{name}"] = mask.astype(np.uint8)
        if self.uv is not None:
            arrays["uv"] = np.asarray(self.uv, dtype=np.float32)
        if self.uv_corner is not None:
            arrays["uv_corner"] = np.asarray(self.uv_corner, dtype=np.float32)
        meta = {"name": self.name, "licence": self.licence, "provenance": self.provenance}
        arrays["meta_json"] = np.frombuffer(
            json.dumps(meta, sort_keys=True).encode(), dtype=np.uint8
        )
        path = Path(path)
        with atomic.atomic_file(path, ".npz") as tmp:
            write_npz_deterministic(tmp, arrays)
        return path

    @classmethod
    def load(cls, path: Path | str) -> MorphableModel:
        """Read a model NPZ written by `save`."""
        path = Path(path)
        if not path.is_file():
            raise InputError(path, "model file not found")
        if not zipfile.is_zipfile(path):  # numpy would say "pickled data", misleadingly
            raise InputError(path, "not a readable model NPZ (not a zip archive: truncated?)")
        try:
            data = np.load(path, allow_pickle=False)
            keys = set(data.files)
        except (OSError, ValueError, zipfile.BadZipFile) as exc:
            raise InputError(path, f"not a readable model NPZ ({exc})") from exc
        required = ("mean", "U", "eigenvalues", "faces", "landmark_faces", "landmark_bary")
        for key in required:
            if key not in keys:
                raise InputError(path, f"missing key {key!r}")
        meta = json.loads(bytes(data["meta_json"]).decode()) if "meta_json" in keys else {}
        regions = {
            k[len("region_") :]: data[k].astype(bool) for k in keys if k.startswith("region_")
        }
        try:
            return cls(
                mean=data["mean"],
                U=data["U"],
                eigenvalues=data["eigenvalues"],
                faces=data["faces"],
                landmark_faces=data["landmark_faces"],
                landmark_bary=data["landmark_bary"],
                regions=regions,
                name=meta.get("name", path.stem),
                licence=meta.get("licence", ""),
                provenance=meta.get("provenance", {}),
                uv=data["uv"] if "uv" in keys else None,
                uv_corner=data["uv_corner"] if "uv_corner" in keys else None,
                landmark_valid=data["landmark_valid"] if "landmark_valid" in keys else None,
            )
        except InputError as exc:
            raise InputError(path, exc.problem) from exc


def write_npz_deterministic(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """An NPZ that `np.load` reads, identical bytes for identical arrays.

    `np.savez_compressed` stamps entries with the current time; this fixes it.
    """
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(arrays):
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.ascontiguousarray(arrays[name]), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, buf.getvalue(), compresslevel=9)


def packaged_model_path(name: str = "open") -> Path:
    """Path of a model shipped inside the package (`headfit/data/<name>_head.npz`)."""
    return Path(__file__).parents[1] / "data" / f"{name}_head.npz"


def load_model(spec: str | Path) -> MorphableModel:
    """`open` (the shipped model) or a path to a model NPZ."""
    if str(spec) == "open":
        path = packaged_model_path("open")
        if not path.is_file():
            raise InputError(path, "the open model is not built (run `headfit model build-open`)")
        return MorphableModel.load(path)
    return MorphableModel.load(spec)
