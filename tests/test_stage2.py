"""Stage 2 on a known head: the cameras, G (the true head) and its silhouettes are
made in the test, stage 1 sees only the face's landmarks, and stage 2 must bring the
scalp to the truth from S_front, converging as it goes."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pycolmap
import pytest

from headfit.core.cameras import Camera
from headfit.core.geometry import Similarity, vertex_normals
from headfit.core.meshio import read_mesh, write_ply
from headfit.core.render import look_at, make_scene, silhouette
from headfit.evaluate.distances import point_to_surface
from headfit.fit.config import FitConfig
from headfit.fit.sampling import allpose
from headfit.fit.stage1 import stage1
from headfit.fit.stage2 import stage2
from headfit.models.model import load_model

# Model (mm) to SfM space: 1 unit = 100 mm, a small rotation and offset
T_TRUE = Similarity(0.01, cv2.Rodrigues(np.array([0.1, -0.2, 0.05]))[0], np.array([0.1, 0, 0.2]))


HAIR_MM = 20.0  # the haired head's hair over the top of its scalp


def hair_of(model, truth: np.ndarray) -> np.ndarray:
    """(V,) mm: a smooth hair volume over the scalp above the ears, HAIR_MM at the top."""
    ear_y = model.landmarks(truth)[[0, 16], 1].max()
    top = truth[:, 1].max()
    w = np.clip((truth[:, 1] - ear_y) / (top - ear_y), 0, 1) ** 0.7
    r = model.regions
    return HAIR_MM * w * ~(r["face"] | r["ears"] | r["neck"])


@pytest.fixture(scope="module")
def known_head(tmp_path_factory):
    return _known_head(tmp_path_factory.mktemp("known_head"), hair=False)


@pytest.fixture(scope="module")
def haired_head(tmp_path_factory):
    return _known_head(tmp_path_factory.mktemp("haired_head"), hair=True)


def _known_head(root: Path, hair: bool):
    """A head drawn from the model's prior, 24 cameras around it (elevation within
    15 degrees), the true landmarks in the frontal ones (yaw within 35 degrees), G =
    the true head (with `hair`, pushed out along its normals by `hair_of`) and its
    silhouettes; stage 1 and the all-pose sample already run."""
    model = load_model("open")
    rng = np.random.default_rng(11)
    alpha = rng.normal(size=model.n_components) * np.sqrt(model.eigenvalues)
    truth = model.shape(alpha)
    outer = truth
    if hair:
        outer = truth + vertex_normals(truth, model.faces) * hair_of(model, truth)[:, None]
    g_verts = T_TRUE.apply(outer)
    write_ply(root / "G.ply", g_verts, model.faces)
    cam = pycolmap.Camera.create_from_model_name(1, "PINHOLE", 1000.0, 960, 720)
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(cam)
    centre = T_TRUE.apply(np.zeros((1, 3)))[0]
    up = T_TRUE.R[:, 1]
    front = T_TRUE.R[:, 2]
    side = np.cross(up, front)
    scene = make_scene(g_verts, model.faces, threads=1)
    frames = []
    (root / "silhouettes").mkdir()
    for i, az in enumerate(np.radians(np.arange(-180, 180, 15.0))):
        el = np.radians(15.0 * np.sin(3 * az))
        d = np.cos(el) * (np.cos(az) * front + np.sin(az) * side) + np.sin(el) * up
        R, t = look_at(centre + 6.0 * d, centre, up=tuple(up))
        name = f"{i:04d}.jpg"
        v = Camera(name, cam, R, t)
        im = pycolmap.Image(name=name, camera_id=cam.camera_id, image_id=i + 1)
        rec.add_image_with_trivial_frame(im, pycolmap.Rigid3d(pycolmap.Rotation3d(R), t))
        cv2.imwrite(str(root / "silhouettes" / f"{i:04d}.png"), silhouette(scene, v))
        yaw = float(np.degrees(az))
        face = None
        if abs(yaw) <= 35:
            px = v.project(T_TRUE.apply(model.landmarks(truth)))[0]
            face = {"points": px.tolist(), "box": [0, 0, 2, 2], "yaw_deg": yaw}
        frames.append(
            {
                "file": name,
                "index": i,
                "face": face,
                "frontal": face is not None,
                "candidates": [face] if face else [],
            }
        )
    (root / "sfm" / "model").mkdir(parents=True)
    rec.write(str(root / "sfm" / "model"))
    names = [f["file"] for f in frames if f["face"]]
    lm = {"frames": frames, "frontal": names, "fit": names[::2], "withheld": names[1::2]}
    (root / "landmarks.json").write_text(json.dumps(lm))
    stage1(root / "G.ply", root / "sfm", root / "landmarks.json", root / "fit", FitConfig())
    allpose(root / "fit" / "stage1.json", root / "sfm", root / "fit" / "allpose.json")
    return model, root, truth


def _scalp_error_mm(model, root: Path, name: str, truth: np.ndarray, fit: str = "fit") -> float:
    """Mean distance (true mm) of a fitted mesh's scalp vertices from the true
    head's, both in SfM space."""
    verts, _ = read_mesh(root / fit / name)
    scalp = model.regions["scalp_top"]
    true_sfm = T_TRUE.apply(truth)
    return float(np.linalg.norm(verts[scalp] - true_sfm[scalp], axis=1).mean() / T_TRUE.s)


def test_stage2_brings_the_scalp_to_the_truth_and_converges(known_head):
    model, root, truth = known_head
    front = _scalp_error_mm(model, root, "S_front_sfm.ply", truth)
    rec = stage2(
        root / "fit" / "stage1.json",
        root / "fit" / "allpose.json",
        root / "silhouettes",
        root / "G.ply",
        root / "sfm",
        root / "fit",
        FitConfig(),
    )
    final = _scalp_error_mm(model, root, "S_final_sfm.ply", truth)
    # the face's landmarks leave the cranium to the prior; the outlines and G fix it
    assert front > 2.0, front
    assert final < 0.35 * front and final < 1.5, (front, final)
    assert len(rec["frames"]) >= 20 and rec["n_scalp_features"] >= 100
    # the alternation converges: the scale is held after its first iterations and the
    # shape steps (RMS vertex motion per iteration) fall below the tolerance, where
    # the loop stops, well before its iteration limit, and says so
    cfg = FitConfig()
    steps = [r["shape_step_mm"] for r in rec["residuals"] if "shape_step_mm" in r]
    assert rec["stopped"]["converged"] and rec["stopped"]["reason"].startswith("converged")
    assert len(steps) < cfg.stage2_iterations, steps
    assert steps[-1] < cfg.stage2_tol_mm <= rec["stopped"]["max_shape_step_mm"], steps
    assert all(s >= cfg.stage2_tol_mm for s in steps[: cfg.stage2_pose_iterations]), steps
    assert rec["stopped"]["last_shape_step_mm"] == steps[-1]
    # the last iterate is the result once converged
    assert rec["chosen_iteration"] == len(rec["residuals"]) - 1
    # a bald head: hair covers none of its scalp
    assert rec["hair_cover"]["share_covered"] < 0.05, rec["hair_cover"]
    # stage 2 returning its start would fail: S_final is not S_front
    sf, _ = read_mesh(root / "fit" / "S_front.ply")
    sfin, _ = read_mesh(root / "fit" / "S_final.ply")
    assert np.abs(sfin - sf).max() > 1.0
    # a bald head (G is the true skin): its hair layer S_outer is S_final within 1 mm
    hair = rec["hair_layer"]
    assert hair["layer"] and hair["thickness_mean_mm"] < 0.5 and hair["share_over_1mm"] < 0.2, hair
    so, _ = read_mesh(root / "fit" / "S_outer.ply")
    assert np.linalg.norm(so - sfin, axis=1).mean() < 1.0


def test_stage2_keeps_the_skin_head_under_hair_and_the_hair_in_s_outer(haired_head):
    model, root, truth = haired_head
    args = (
        root / "fit" / "stage1.json",
        root / "fit" / "allpose.json",
        root / "silhouettes",
        root / "G.ply",
        root / "sfm",
    )
    rec = stage2(*args, root / "fit", FitConfig())
    cover = rec["hair_cover"]
    assert cover["share_covered"] > 0.3, cover
    front = _scalp_error_mm(model, root, "S_front_sfm.ply", truth)
    final = _scalp_error_mm(model, root, "S_final_sfm.ply", truth)
    # under the hair G says only that the skin is not outside it: S_final stays the
    # skin head the face and the prior give (S_front's, within 1 mm), not the hair
    # 20 mm out
    assert final < front + 1.0, (front, final)
    # the hair is in S_outer: over the scalp's top it lies on the true outer surface
    top = model.regions["scalp_top"]
    outer = truth + vertex_normals(truth, model.faces) * hair_of(model, truth)[:, None]
    so, _ = read_mesh(root / "fit" / "S_outer_sfm.ply")
    so_mm = (so - T_TRUE.t) @ T_TRUE.R / T_TRUE.s  # SfM -> the truth's model mm
    err = float(point_to_surface(so_mm[top], outer, model.faces).mean())
    scalp = ~(model.regions["face"] | model.regions["ears"] | model.regions["neck"])
    true_mean = float(hair_of(model, truth)[scalp].mean())
    assert err < 3.0, err
    assert abs(rec["hair_layer"]["thickness_mean_mm"] - true_mean) < 2.0, (true_mean, rec)
    assert rec["stopped"]["converged"], rec["stopped"]
    # the cover turned off, stage 2 pulls the skin head out onto the hair
    off = stage2(*args, root / "fit_off", FitConfig(hair_min_mm=0))
    assert off["hair_cover"]["reason"].startswith("off")
    pulled = _scalp_error_mm(model, root, "S_final_sfm.ply", truth, "fit_off")
    assert pulled > final + 3.0, (final, pulled)


def test_stage2_names_a_missing_frame_and_writes_nothing(known_head, tmp_path):
    from headfit.core.errors import InputError

    model, root, truth = known_head
    out = tmp_path / "fit"
    with pytest.raises(InputError, match=r"no_frames/\d+\.jpg: frame missing: stage 2 reads"):
        stage2(
            root / "fit" / "stage1.json",
            root / "fit" / "allpose.json",
            root / "silhouettes",
            root / "G.ply",
            root / "sfm",
            out,
            FitConfig(),
            frames_dir=tmp_path / "no_frames",
        )
    assert not out.exists() or not any(out.iterdir())
