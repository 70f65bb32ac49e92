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
from headfit.core.geometry import Similarity
from headfit.core.meshio import read_mesh, write_ply
from headfit.core.render import look_at, make_scene, silhouette
from headfit.fit.config import FitConfig
from headfit.fit.sampling import allpose
from headfit.fit.stage1 import stage1
from headfit.fit.stage2 import stage2
from headfit.models.model import load_model

# Model (mm) to SfM space: 1 unit = 100 mm, a small rotation and offset
T_TRUE = Similarity(0.01, cv2.Rodrigues(np.array([0.1, -0.2, 0.05]))[0], np.array([0.1, 0, 0.2]))


@pytest.fixture(scope="module")
def known_head(tmp_path_factory):
    """A head drawn from the model's prior, 24 cameras around it (elevation within
    15 degrees), the true landmarks in the frontal ones (yaw within 35 degrees), G =
    the true head and its silhouettes; stage 1 and the all-pose sample already run."""
    model = load_model("open")
    root = tmp_path_factory.mktemp("known_head")
    rng = np.random.default_rng(11)
    alpha = rng.normal(size=model.n_components) * np.sqrt(model.eigenvalues)
    truth = model.shape(alpha)
    g_verts = T_TRUE.apply(truth)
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


def _scalp_error_mm(model, root: Path, name: str, truth: np.ndarray) -> float:
    """Mean distance (true mm) of a fitted mesh's scalp vertices from the true
    head's, both in SfM space."""
    verts, _ = read_mesh(root / "fit" / name)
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
    # the alternation settles: its shape steps (RMS vertex motion per iteration) fall
    # from about 2 mm to about 0.05 mm, where they level off rather than reach zero;
    # the record says it stopped at its iteration limit and how far it still moved
    steps = [r["shape_step_mm"] for r in rec["residuals"] if "shape_step_mm" in r]
    assert len(steps) == FitConfig().stage2_iterations
    assert rec["stopped"]["last_shape_step_mm"] == steps[-1]
    assert rec["stopped"]["reason"].startswith("the iteration limit")
    assert steps[-1] < 0.05 * steps[0] and steps[-1] < 0.1, steps
    # stage 2 returning its start would fail: S_final is not S_front
    sf, _ = read_mesh(root / "fit" / "S_front.ply")
    sfin, _ = read_mesh(root / "fit" / "S_final.ply")
    assert np.abs(sfin - sf).max() > 1.0
    # a bald head (G is the true skin): its hair layer S_outer is S_final within 1 mm
    hair = rec["hair_layer"]
    assert hair["layer"] and hair["thickness_mean_mm"] < 0.5 and hair["share_over_1mm"] < 0.2, hair
    so, _ = read_mesh(root / "fit" / "S_outer.ply")
    assert np.linalg.norm(so - sfin, axis=1).mean() < 1.0
