"""The synthesiser: ground truth consistent with the rendered video, dlib on its
frontal frames, determinism, and the annotation file."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import run_cli

from headfit.core.cameras import Camera
from headfit.core.errors import ConfigError
from headfit.core.meshio import read_mesh
from headfit.models.annotations import ratios, read_annotations
from headfit.synth import synth


def _decode(path: Path) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    return frames


def _cameras(truth: dict) -> list[Camera]:
    K = np.array(truth["intrinsics"]["K"])
    w, h = truth["intrinsics"]["width"], truth["intrinsics"]["height"]
    cams = []
    for fr in truth["frames"]:
        m = np.array(fr["cam_from_world"])
        cams.append(Camera.pinhole(K, w, h, m[:3, :3], m[:3, 3]))
    return cams


@pytest.fixture
def frontal(frontal_synth) -> tuple[synth.SynthConfig, Path]:
    """A partial orbit over the face at 1080p (yaws within about +-35 degrees)."""
    return frontal_synth


def test_outputs_exist_and_video_decodes(frontal):
    cfg, out = frontal
    frames = _decode(out / "video.mp4")
    assert len(frames) == cfg.n_frames and frames[0].shape == (1080, 1920, 3)
    truth = synth.load_truth(out)
    assert len(truth["frames"]) == cfg.n_frames == len(truth["landmarks"])
    assert truth["units"] == "mm" and len(truth["alpha"]) > 30
    assert 1.0 < truth["deformation_rms_mm"] < 5.0
    v, f = read_mesh(out / "truth" / "mesh.ply")
    assert len(v) == 3138 and len(f) == 6232


def test_true_mesh_projects_onto_the_rendered_head(frontal):
    """Project truth/mesh.ply with the cameras in truth.json (an independent polygon
    fill) and compare with the renderer's head mask: IoU >= 0.99."""
    cfg, out = frontal
    truth = synth.load_truth(out)
    v, f = read_mesh(out / "truth" / "mesh.ply")
    model = synth.load_model(cfg.model)
    subject = synth.make_subject(cfg, model)
    world = synth.build_world(subject, np.random.default_rng([cfg.seed, 31337]), threads=1)
    cams = _cameras(truth)
    K = cams[0].K
    renderer = synth.Renderer(
        world, subject, cfg.width, cfg.height, K, np.array([0, -1.0, -1]), 0.4
    )
    for i in (0, 5, 11):
        _, rendered = renderer.render(cams[i])
        uv, z = cams[i].project(v)
        assert (z > 0).all()
        # rasterise at 8x, pixel centres at +0.5 as the camera convention says
        S = 8
        big = np.zeros((cfg.height * S, cfg.width * S), np.uint8)
        pts = np.round((uv * S - 0.5) * 16).astype(np.int32)
        for tri in pts[f]:  # one by one: fillPoly on many contours fills even-odd
            cv2.fillConvexPoly(big, tri, 1, lineType=cv2.LINE_8, shift=4)
        projected = (
            cv2.resize(
                big.astype(np.float32), (cfg.width, cfg.height), interpolation=cv2.INTER_AREA
            )
            >= 0.5
        )
        iou = (projected & rendered).sum() / (projected | rendered).sum()
        assert iou >= 0.99, (i, iou)


def test_dlib_finds_the_face_and_agrees_with_true_landmarks(frontal):
    from headfit.models.check import synth_video_agreement

    _, out = frontal
    r = synth_video_agreement(out, max_yaw=30.0, downscale=1.0)
    print(f"synth dlib: {r}")
    assert r["frames_within_yaw"] >= 8
    assert r["found_fraction"] >= 0.9
    assert r["rms_iod_no_jawline"] <= 0.05


def test_same_seed_same_frames_and_truth(tmp_path):
    cfg = synth.SynthConfig(seed=5, session=2, n_frames=4, width=320, height=180, workers=2)
    a, b = synth.run(cfg, tmp_path / "a"), synth.run(cfg, tmp_path / "b")
    fa, fb = _decode(a / "video.mp4"), _decode(b / "video.mp4")
    assert len(fa) == 4 and all(np.array_equal(x, y) for x, y in zip(fa, fb, strict=True))
    assert (a / "truth" / "truth.json").read_bytes() == (b / "truth" / "truth.json").read_bytes()
    assert (a / "truth" / "mesh.ply").read_bytes() == (b / "truth" / "mesh.ply").read_bytes()
    # another session: same subject, another capture
    c = synth.run(
        synth.SynthConfig(seed=5, session=3, n_frames=4, width=320, height=180), tmp_path / "c"
    )
    assert (c / "truth" / "mesh.ply").read_bytes() == (a / "truth" / "mesh.ply").read_bytes()
    ta, tc = synth.load_truth(a), synth.load_truth(c)
    assert ta["frames"][0]["cam_from_world"] != tc["frames"][0]["cam_from_world"]


def test_annotation_file_matches_truth_ratios(frontal):
    cfg, out = frontal
    ann = read_annotations(out / "truth" / "annotations.json")
    r = ratios(ann["measurements"])
    truth = synth.load_truth(out)
    assert r["portrait_height_width"] == pytest.approx(truth["ratios"]["portrait_height_width"])
    # a near-frontal perspective view reads roughly the 3D proportions
    assert r["portrait_height_width"] == pytest.approx(
        truth["ratios"]["height_breadth_3d"], rel=0.15
    )
    views = {m["view"] for m in ann["measurements"]}
    assert views == {"portrait", "lateral"}


def test_cli_rejects_bad_options(tmp_path):
    proc = run_cli("synth", "--seed", "1", "--out", str(tmp_path / "x"), "--frames", "1")
    assert proc.returncode == 2 and "at least 2 frames" in proc.stderr
    assert not (tmp_path / "x").exists()
    proc = run_cli("synth", "--out", str(tmp_path / "y"), "--hair", "short", "--scalp", "bald_skin")
    assert proc.returncode == 2 and "scalp 'bald_skin' needs hair 'bald'" in proc.stderr
    assert not (tmp_path / "y").exists()
    proc = run_cli("synth", "--out", str(tmp_path / "z"), "--sway-mm", "80")
    assert proc.returncode == 2 and "sway_mm must be in [0, 50]" in proc.stderr
    assert not (tmp_path / "z").exists()
    # a sample sheet's hair name reaches the synthesiser, which names the styles
    with pytest.raises(ConfigError, match="hair must be one of bald, crop, short"):
        synth.SynthConfig(hair="mohawk")
    with pytest.raises(ConfigError, match="hair_colour must be one of dark, fair"):
        synth.SynthConfig(hair="short", hair_colour="green")


def test_bald_skin_lowers_the_scalp_contrast_only():
    """The bald-skin scalp has a fraction of the face's fine-scale contrast; the face
    (and a textured subject's scalp, like its face) are as before."""
    small = {"seed": 3, "width": 960, "height": 540}
    textured = synth.region_contrast(synth.SynthConfig(**small))
    bald = synth.region_contrast(synth.SynthConfig(**small, scalp="bald_skin"))
    assert bald["face"] == textured["face"] > 0.02
    assert 0.6 < textured["scalp"] / textured["face"] < 1.6
    assert bald["scalp"] < 0.35 * bald["face"]


def test_bad_annotation_file_is_named(tmp_path):
    from headfit.core.errors import InputError

    p = tmp_path / "a.json"
    p.write_text(
        json.dumps({"measurements": [{"view": "portrait", "source_index": 3, "points": {}}]})
    )
    with pytest.raises(InputError, match=r"a.json: measurement 0 \(portrait\): point 'vertex'"):
        read_annotations(p)


def test_a_swaying_sitter_is_rendered_where_the_head_frame_cameras_see_it(tmp_path: Path):
    """The head and torso move relative to the room by the configured sway; the
    truth's cameras are the head's: the swaying render's head is where the still
    head is through the truth's camera, and not where the room's camera sees it."""
    cfg = synth.SynthConfig(
        seed=3, n_frames=12, width=320, height=180, workers=1, sway_mm=15.0, sway_deg=5.0
    )
    out = synth.run(cfg, tmp_path / "sway")
    truth = synth.load_truth(out)
    sway = truth["sway"]
    assert sway["max_mm"] == pytest.approx(15.0, rel=1e-6)
    assert sway["max_deg"] == pytest.approx(5.0, rel=0.1)
    model = synth.load_model(cfg.model)
    subject = synth.make_subject(cfg, model)
    world = synth.build_world(subject, np.random.default_rng([cfg.seed, 31337]), threads=1)
    head_cams = _cameras(truth)
    K = head_cams[0].K
    light = np.array([0, -1.0, -1])
    renderer = synth.Renderer(world, subject, cfg.width, cfg.height, K, light, 0.4)

    def iou(a: np.ndarray, b: np.ndarray) -> float:
        return float((a & b).sum() / (a | b).sum())

    still_room = []
    for i in range(cfg.n_frames):
        m = np.array(sway["cam_from_room"][i])
        room_cam = Camera.pinhole(K, cfg.width, cfg.height, m[:3, :3], m[:3, 3])
        pose = np.array(sway["room_from_head"][i])
        _, swaying = renderer.render(room_cam, pose=(pose[:3, :3], pose[:3, 3]))
        _, still = renderer.render(head_cams[i])
        assert iou(swaying, still) >= 0.98, i
        still_room.append(iou(swaying, renderer.render(room_cam)[1]))
    assert min(still_room) < 0.9  # the room's cameras miss the moved head


@pytest.mark.parametrize(("style", "lo", "hi"), [("short", 10.0, 25.0), ("bun", 70.0, 115.0)])
def test_a_haired_subject_has_its_hair_layer_in_the_truth_and_in_the_frames(
    tmp_path: Path, style: str, lo: float, hi: float
):
    """The hair is the skin pushed out along its normals by the thickness in
    truth/hair.npz; the rendered head (skin and hair) is where truth/outer.ply
    projects through the truth's cameras, and its hair is dark where the skin is not."""
    from headfit.core.geometry import vertex_normals
    from headfit.core.render import make_scene, silhouette

    cfg = synth.SynthConfig(
        seed=4, n_frames=6, width=480, height=270, workers=1, hair=style, hair_colour="dark"
    )
    out = synth.run(cfg, tmp_path / style)
    truth = synth.load_truth(out)
    skin, faces = read_mesh(out / "truth" / "mesh.ply")
    outer, _ = read_mesh(out / "truth" / "outer.ply")
    per_vertex = np.load(out / "truth" / "hair.npz")
    t, covered = per_vertex["thickness_mm"], per_vertex["covered"]
    assert truth["hair"]["style"] == style and truth["hair"]["covered_vertices"] == covered.sum()
    assert lo <= t.max() <= hi and (t[~covered] == 0).all() and (t[covered] >= 0.5).all()
    model = synth.load_model(cfg.model)
    assert not covered[model.regions["face"]].any()  # hair never grows on the face
    n = vertex_normals(skin, faces)
    assert np.allclose(outer, skin + n * t[:, None], atol=1e-3)  # PLY stores float32
    scene = make_scene(outer, faces, threads=1)
    subject = synth.make_subject(cfg, model)
    world = synth.build_world(subject, np.random.default_rng([cfg.seed, 31337]), threads=1)
    cams = _cameras(truth)
    renderer = synth.Renderer(
        world, subject, cfg.width, cfg.height, cams[0].K, np.array([0, -1.0, -1]), 0.4
    )
    frames = _decode(out / "video.mp4")
    for i in (0, 3):
        img, head = renderer.render(cams[i])
        sil = silhouette(scene, cams[i]) > 0
        assert (sil & head).sum() / (sil | head).sum() >= 0.93, i
        # the encoded frame shows the same dark hair over the lighter skin
        hair_px = sil & ~(silhouette(make_scene(skin, faces, threads=1), cams[i]) > 0)
        if hair_px.sum() > 50:
            grey = cv2.cvtColor(frames[i], cv2.COLOR_BGR2GRAY)
            face_px = silhouette(make_scene(skin, faces, threads=1), cams[i]) > 0
            assert grey[hair_px].mean() < grey[face_px & ~hair_px].mean() - 20


def test_a_receded_hairline_loses_hair_at_the_front_only():
    """`hair_recede_mm`: the hair within 10 mm of the front hairline is gone, the
    back of the head keeps every strand of the same subject's hair."""
    from headfit.models.model import load_model
    from headfit.synth.subject import make_subject

    model = load_model("open")
    base = make_subject(synth.SynthConfig(seed=1, hair="short"), model)
    rec = make_subject(synth.SynthConfig(seed=1, hair="short", hair_recede_mm=10.0), model)
    c0, c1 = base.hair_layer.covered, rec.hair_layer.covered
    v = base.vertices
    lost = c0 & ~c1
    assert not (c1 & ~c0).any()  # no hair grows
    front = v[:, 2] > model.landmarks(v)[[0, 16], 2].mean()  # before the ears
    assert lost.sum() >= 20 and front[lost].all()  # the front and the temples
    np.testing.assert_array_equal(
        base.hair_layer.thickness[~front], rec.hair_layer.thickness[~front]
    )
    # the hair left in front stands at least 10 mm from the old hairline
    from scipy.spatial import cKDTree

    skin_faces = model.faces[(~c0[model.faces]).any(axis=1)]
    old_line = lost & np.isin(np.arange(len(v)), skin_faces)
    d, _ = cKDTree(v[old_line]).query(v[c1 & front])
    assert d.min() >= 10.0
    with pytest.raises(ConfigError, match="hair_recede_mm"):
        synth.SynthConfig(hair="bald", hair_recede_mm=5.0)
    with pytest.raises(ConfigError, match="hair_recede_mm"):
        synth.SynthConfig(hair="short", hair_recede_mm=-1.0)
