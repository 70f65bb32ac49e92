"""Import an existing reconstruction instead of computing one: COLMAP or Meshroom.

Chosen per sample by the sheet's `reconstruction` column (`colmap:PATH` or
`meshroom:PATH`). The sample's `path` must be the folder of images the
reconstruction was made from: the frames stage records each frame's
`source_file`, which is how the reconstruction's images are matched to frames
(frames it did not register stay unregistered). Cameras are rescaled when the
frames were resized (`frames.max_side`).

Output: the same contracts as computing them: `sfm/model/` (COLMAP binary, frames
named as in `frames/`), `sfm/summary.json`, and, when the import has a mesh,
`dense/mesh_raw.ply` and `dense/fused.ply` (its vertices) plus `dense/summary.json`.

Meshroom (AliceVision SfMData JSON, `cameras.sfm` / `sfm.json`): a pose stores
`rotation` as 9 numbers which, read row-major, are the camera-to-world rotation,
and `center`, the camera centre in world coordinates; AliceVision's camera frame
is x right, y down, z forward like COLMAP's. `principalPoint` is an offset from the
image centre in current AliceVision versions and absolute pixels in old ones
(told apart by its size). Distortion: `radial1` and `radial3` map to COLMAP's
RADIAL / FULL_OPENCV models, `brown` to OPENCV.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from headfit.core.atomic import atomic_dir, read_json, write_json
from headfit.core.errors import InputError
from headfit.core.log import get_logger
from headfit.core.meshio import read_mesh, write_ply

log = get_logger()


# -- reading ----------------------------------------------------------------------------
def _colmap_model_dir(path: Path) -> Path:
    for cand in (path, path / "sparse" / "0", path / "sparse", path / "model"):
        if any((cand / f"cameras.{ext}").is_file() for ext in ("bin", "txt")):
            return cand
    raise InputError(path, "no COLMAP model here (cameras.bin/.txt, or sparse/0/)")


def _colmap_mesh(path: Path) -> Path | None:
    for name in ("meshed-poisson.ply", "meshed-delaunay.ply", "mesh.ply"):
        for cand in (path / name, path / "dense" / name, path / "dense" / "0" / name):
            if cand.is_file():
                return cand
    return None


def read_colmap(path: Path) -> tuple[list[dict[str, Any]], Path | None]:
    """Views (name, camera model/params/size, cam_from_world) of a COLMAP model."""
    import pycolmap

    model_dir = _colmap_model_dir(path)
    try:
        rec = pycolmap.Reconstruction(str(model_dir))
    except Exception as exc:  # pycolmap raises RuntimeError/ValueError for bad files
        raise InputError(model_dir, f"not a readable COLMAP model ({exc})") from exc
    views = []
    for im in rec.images.values():
        if not im.has_pose:
            continue
        cam = rec.cameras[im.camera_id]
        m = np.eye(4)
        m[:3] = im.cam_from_world().matrix()
        views.append(
            {
                "name": Path(im.name).name,
                "model": cam.model.name,
                "params": np.asarray(cam.params, float),
                "width": cam.width,
                "height": cam.height,
                "cam_from_world": m,
            }
        )
    return views, _colmap_mesh(path)


def _find_sfm_json(path: Path) -> Path:
    if path.is_file():
        return path
    for pattern in ("cameras.sfm", "sfm.json", "*.sfm", "**/cameras.sfm", "**/sfm.json"):
        found = sorted(path.glob(pattern))
        if found:
            return found[0]
    raise InputError(path, "no Meshroom SfMData file here (cameras.sfm or sfm.json)")


def _meshroom_mesh(path: Path) -> Path | None:
    root = path if path.is_dir() else path.parent
    for pattern in ("texturedMesh.obj", "mesh.obj", "*.obj", "**/texturedMesh.obj", "**/mesh.obj"):
        found = sorted(root.glob(pattern))
        if found:
            return found[0]
    return None


def _meshroom_camera(intr: dict[str, Any], where: Path) -> tuple[str, np.ndarray, int, int]:
    w, h = int(intr["width"]), int(intr["height"])
    if "pxFocalLength" in intr:
        f = intr["pxFocalLength"]
        fx, fy = (float(f[0]), float(f[1])) if isinstance(f, list) else (float(f), float(f))
    elif "focalLength" in intr and "sensorWidth" in intr:
        fx = float(intr["focalLength"]) * w / float(intr["sensorWidth"])
        fy = fx / float(intr.get("pixelRatio", 1.0))  # AliceVision: pixelRatio = fx / fy
    else:
        raise InputError(where, f"intrinsic {intr.get('intrinsicId')} has no focal length")
    pp = [float(x) for x in intr.get("principalPoint", [0, 0])]
    if abs(pp[0]) < 0.25 * w and abs(pp[1]) < 0.25 * h:  # offset from the centre
        cx, cy = w / 2 + pp[0], h / 2 + pp[1]
    else:
        cx, cy = pp
    dist = [float(x) for x in intr.get("distortionParams", [])]
    kind = intr.get("type", "pinhole")
    if kind == "pinhole" or not any(dist):
        return "PINHOLE", np.array([fx, fy, cx, cy]), w, h
    if kind == "radial1":
        return "RADIAL", np.array([(fx + fy) / 2, cx, cy, dist[0], 0.0]), w, h
    if kind == "radial3":
        k1, k2, k3 = (dist + [0, 0, 0])[:3]
        return "FULL_OPENCV", np.array([fx, fy, cx, cy, k1, k2, 0, 0, k3, 0, 0, 0]), w, h
    if kind == "brown":  # k1 k2 k3 t1 t2
        k1, k2, _k3, t1, t2 = (dist + [0] * 5)[:5]
        return "OPENCV", np.array([fx, fy, cx, cy, k1, k2, t1, t2]), w, h
    raise InputError(where, f"camera type {kind!r} is not supported (pinhole, radial1/3, brown)")


def read_meshroom(path: Path) -> tuple[list[dict[str, Any]], Path | None]:
    """Views of an AliceVision SfMData JSON file."""
    sfm_file = _find_sfm_json(path)
    try:
        data = json.loads(sfm_file.read_text())
    except (OSError, ValueError) as exc:
        raise InputError(sfm_file, f"not a readable SfMData JSON file ({exc})") from exc
    intrinsics = {str(i["intrinsicId"]): i for i in data.get("intrinsics", [])}
    poses = {str(p["poseId"]): p["pose"]["transform"] for p in data.get("poses", [])}
    views = []
    for v in data.get("views", []):
        pose = poses.get(str(v.get("poseId")))
        intr = intrinsics.get(str(v.get("intrinsicId")))
        if pose is None or intr is None:
            continue  # not reconstructed
        model, params, w, h = _meshroom_camera(intr, sfm_file)
        R_c2w = np.array([float(x) for x in pose["rotation"]]).reshape(3, 3)
        C = np.array([float(x) for x in pose["center"]])
        m = np.eye(4)
        m[:3, :3] = R_c2w.T
        m[:3, 3] = -R_c2w.T @ C
        views.append(
            {
                "name": Path(v["path"]).name,
                "model": model,
                "params": params,
                "width": w,
                "height": h,
                "cam_from_world": m,
            }
        )
    if not views:
        raise InputError(sfm_file, "no reconstructed view (views with a pose and intrinsics)")
    return views, _meshroom_mesh(path)


def has_mesh(spec: str) -> bool:
    """Whether an import spec (`colmap:PATH`, `meshroom:PATH`) brings a mesh."""
    kind, _, target = spec.partition(":")
    path = Path(target)
    if not path.exists():
        return False
    if kind == "colmap":
        return _colmap_mesh(path) is not None
    return kind == "meshroom" and _meshroom_mesh(path) is not None


# -- writing ----------------------------------------------------------------------------
def _scaled_params(model: str, params: np.ndarray, sx: float, sy: float) -> np.ndarray:
    import pycolmap

    cam = pycolmap.Camera.create_from_model_name(1, model, 1.0, 100, 100)
    p = np.asarray(params, float).copy()
    f_idx = list(cam.focal_length_idxs())
    pp_idx = list(cam.principal_point_idxs())
    if len(f_idx) == 1:
        p[f_idx[0]] *= (sx + sy) / 2
    else:
        p[f_idx[0]] *= sx
        p[f_idx[1]] *= sy
    p[pp_idx[0]] *= sx
    p[pp_idx[1]] *= sy
    return p


def build_reconstruction(views: list[dict[str, Any]], meta: dict[str, Any], where: Path):
    """A pycolmap Reconstruction of the views that match frames, named as the frames."""
    import pycolmap

    by_source = {}
    for f in meta["frames"]:
        if f.get("source_file"):
            by_source[f["source_file"]] = f
    rec = pycolmap.Reconstruction()
    cameras: dict[tuple, int] = {}
    matched = 0
    for v in sorted(views, key=lambda x: x["name"]):
        frame = by_source.get(v["name"])
        if frame is None:
            continue
        sx, sy = frame["width"] / v["width"], frame["height"] / v["height"]
        if abs(sx - sy) > 0.01 * max(sx, sy):
            raise InputError(
                where,
                f"{v['name']}: the frame's aspect ratio differs from the "
                "reconstruction's camera (rotated images?)",
            )
        params = _scaled_params(v["model"], v["params"], sx, sy)
        key = (v["model"], tuple(np.round(params, 6)), frame["width"], frame["height"])
        if key not in cameras:
            cam = pycolmap.Camera.create_from_model_name(
                len(cameras) + 1, v["model"], 1.0, frame["width"], frame["height"]
            )
            cam.params = params
            rec.add_camera_with_trivial_rig(cam)
            cameras[key] = cam.camera_id
        m = v["cam_from_world"]
        image = pycolmap.Image(name=frame["file"], camera_id=cameras[key], image_id=matched + 1)
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(m[:3, :3]), m[:3, 3])
        rec.add_image_with_trivial_frame(image, pose)
        matched += 1
    if matched < 3:
        raise InputError(
            where,
            f"{matched} of its {len(views)} images match the sample's frames (by file "
            "name): the sample's path must be the image folder the reconstruction used",
        )
    return rec


def run(
    spec: str,
    frames_meta: Path | str,
    sfm_out: Path | str,
    dense_out: Path | str | None = None,
    ground_truth: Path | str | None = None,
) -> dict[str, Any]:
    """Import `colmap:PATH` or `meshroom:PATH` into `sfm/` (and `dense/` with a mesh)."""
    kind, _, target = spec.partition(":")
    path = Path(target)
    if kind not in ("colmap", "meshroom") or not target:
        raise InputError(spec, "reconstruction must be 'colmap:PATH' or 'meshroom:PATH'")
    if not path.exists():
        raise InputError(path, "reconstruction path does not exist")
    meta = read_json(frames_meta)
    views, mesh_path = read_colmap(path) if kind == "colmap" else read_meshroom(path)
    rec = build_reconstruction(views, meta, path)
    sfm_out = Path(sfm_out)
    sfm_out.mkdir(parents=True, exist_ok=True)
    with atomic_dir(sfm_out / "model") as tmp:
        rec.write_binary(str(tmp))
    n = len(meta["frames"])
    summary: dict[str, Any] = {
        "imported": spec,
        "n_frames": n,
        "registered": rec.num_reg_images(),
        "registered_fraction": round(rec.num_reg_images() / n, 4),
        "mesh": str(mesh_path) if mesh_path else None,
        # the cameras are the importer's: whether they follow the head is theirs
        "head_frame": {"used": "imported", "reason": "the cameras were imported"},
    }
    if ground_truth:
        from headfit.recon.truth import camera_errors

        summary["truth"] = camera_errors(rec, meta, ground_truth)
    write_json(sfm_out / "summary.json", summary)
    if dense_out is not None and mesh_path is not None:
        v, f = read_mesh(mesh_path)
        dense_out = Path(dense_out)
        with atomic_dir(dense_out) as tmp:
            write_ply(tmp / "mesh_raw.ply", v, f)
            write_ply(tmp / "fused.ply", v, np.zeros((0, 3), np.int32))
            # the imported mesh is G's surface as it is: no visual hull filled it
            write_ply(tmp / "hull.ply", np.zeros((0, 3)), np.zeros((0, 3), np.int32))
            write_json(
                tmp / "summary.json",
                {"imported": str(mesh_path), "mesh_raw_vertices": len(v), "mesh_raw_faces": len(f)},
            )
    log.info(
        "import: %s -> %d of %d frames registered%s",
        spec,
        rec.num_reg_images(),
        n,
        f", mesh {mesh_path.name}" if mesh_path else "",
    )
    return summary
