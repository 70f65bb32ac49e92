"""Reconstruction stages on a small synthetic video, against its ground truth."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pycolmap
import pytest
from conftest import run_cli

from headfit.core import cameras, render
from headfit.core.atomic import read_json
from headfit.core.cameras import Camera
from headfit.core.errors import HeadfitError
from headfit.core.geometry import Similarity, umeyama
from headfit.core.meshio import read_mesh, write_ply
from headfit.core.render import Scene
from headfit.recon import dense, dense_stage, fusion, mesh, sfm, silhouettes
from headfit.recon import importers as recon_import
from headfit.recon.segment import SilhouetteConfig
from headfit.recon.truth import truth_similarity
from headfit.synth import synth

SFM = sfm.SfmConfig(max_image_size=960, threads=2)
DENSE = dense.DenseConfig(work_max_side=480, n_refs=30, threads=2)


def _framed_video(root: Path, cfg: synth.SynthConfig) -> Path:
    """Render `cfg` into root/synth and frame every frame into root/video."""
    synth.run(cfg, root / "synth")
    out = root / "video"
    r = run_cli(
        "frames",
        "--input",
        str(root / "synth" / "video.mp4"),
        "--out-dir",
        str(out),
        "--n-frames",
        str(cfg.n_frames),
    )
    assert r.returncode == 0, r.stderr
    return out


@pytest.fixture(scope="module")
def video(tmp_path_factory) -> dict[str, Path]:
    """60 frames at 960x540 around a synthetic head, framed, with SfM run once."""
    root = tmp_path_factory.mktemp("recon")
    cfg = synth.SynthConfig(seed=7, n_frames=60, width=960, height=540, workers=2)
    out = _framed_video(root, cfg)
    sfm.run(out / "frames", out / "sfm", SFM, ground_truth=root / "synth")
    return {"root": root, "synth": root / "synth", "out": out}


def test_umeyama_recovers_a_known_similarity():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(30, 3))
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    R = q * np.sign(np.linalg.det(q))
    dst = 2.5 * src @ R.T + [1.0, -2.0, 3.0]
    sim = umeyama(src, dst)
    assert sim.s == pytest.approx(2.5)
    np.testing.assert_allclose(sim.R, R, atol=1e-9)
    np.testing.assert_allclose(sim.apply(src), dst, atol=1e-9)
    with pytest.raises(HeadfitError, match="collinear"):
        umeyama(np.outer(np.arange(5.0), [1, 2, 3]), np.outer(np.arange(5.0), [1, 2, 3]))


def test_loop_pairs_skip_what_sequential_matching_covers():
    names = [f"{i:04d}.jpg" for i in range(100)]
    pairs = sfm.loop_pairs(names, every=10, overlap=10)
    idx = [(int(a[:4]), int(b[:4])) for a, b in pairs]
    assert all(j - i > 10 and i % 10 == 0 and j % 10 == 0 for i, j in idx)
    assert len(pairs) == 45 - 9  # 10 choose 2, minus the 9 pairs 10 apart
    assert sfm.loop_pairs(names, every=0, overlap=10) == []


def test_sfm_registers_every_frame_with_true_poses(video):
    s = read_json(video["out"] / "sfm" / "summary.json")
    assert s["registered_fraction"] >= 0.95
    assert s["truth"]["centre_error_median_rel"] <= 0.01
    assert s["truth"]["rotation_error_median_deg"] <= 0.5
    assert s["n_models"] >= 1 and s["reprojection_error_px"] < 1.5
    assert (video["out"] / "sfm" / "model" / "images.bin").is_file()


def test_sfm_registers_the_frames_between_keyframes_by_tracking(tmp_path):
    """Map every other frame of a video 1.5 degrees per frame apart (the benchmark's
    spacing), track into the others: every frame is registered, the tracked ones as
    accurately as the keyframes, with their points as observations."""
    from headfit.recon.truth import (
        align_cameras,
        camera_centres,
        matched_cameras,
        reconstruction_poses,
    )

    cfg = synth.SynthConfig(
        seed=7, n_frames=40, width=640, height=360, azimuth_span_deg=60.0, workers=2
    )
    out = _framed_video(tmp_path, cfg)
    scfg = sfm.SfmConfig(max_image_size=640, threads=2, max_keyframes=20)
    s = sfm.run(out / "frames", out / "sfm", scfg, ground_truth=tmp_path / "synth")
    assert s["keyframes"] == 20 and s["registered_by_tracking"] == 20
    assert s["registered"] == 40
    assert s["truth"]["centre_error_median_rel"] <= 0.01
    assert s["truth"]["rotation_error_median_deg"] <= 0.5
    rec = cameras.load_model(out / "sfm")
    names, est, ref = matched_cameras(
        reconstruction_poses(rec),
        read_json(out / "frames.json"),
        synth.load_truth(tmp_path / "synth"),
    )
    sim, all_err = align_cameras(est, ref)
    err = np.linalg.norm(sim.apply(camera_centres(est)) - camera_centres(ref), axis=1)
    tracked = np.array([int(n[:4]) % 2 == 1 for n in names])
    assert tracked.sum() == 20
    assert np.median(err[tracked]) <= 0.01 * all_err["orbit_radius_mm"]
    assert err[tracked].max() <= 3 * max(err[~tracked].max(), 1.0)
    # a tracked frame's points are observations of the model's 3D points
    im = rec.find_image_with_name("0001.jpg")
    obs = [p for p in im.points2D if p.has_point3D()]
    assert len(obs) >= 40
    cam = rec.cameras[im.camera_id]
    xyz = np.array([rec.points3D[p.point3D_id].xyz for p in obs])
    uv = cam.img_from_cam(
        xyz @ im.cam_from_world().rotation.matrix().T + im.cam_from_world().translation
    )
    assert np.median(np.linalg.norm(uv - np.array([p.xy for p in obs]), axis=1)) < 1.5
    assert any(te.image_id == im.image_id for te in rec.points3D[obs[0].point3D_id].track.elements)
    # the database holds the keyframes only
    db = pycolmap.Database.open(str(out / "sfm" / "database.db"))
    assert db.num_images() == 20
    db.close()
    # the tracked poses do not depend on the thread count: the frames between the
    # keyframes again (under new names), on one thread and on three
    from headfit.recon.sfm_track import TrackConfig, register_between

    again = tmp_path / "again"
    again.mkdir()
    order = sorted(p.name for p in (out / "frames").glob("*.jpg"))
    keys = order[::2]
    names = [n if n in keys else "x" + n for n in order]
    for n, new in zip(order, names, strict=True):
        (again / new).symlink_to(out / "frames" / n)
    poses = []
    for threads in (1, 3):
        model = cameras.load_model(out / "sfm")
        got = register_between(model, again, names, keys, TrackConfig(work_max_side=640), threads)
        assert got == {"tracked": 20, "not_tracked": []}
        poses.append(
            {
                im.name: im.cam_from_world().matrix()
                for im in model.images.values()
                if im.name.startswith("x")
            }
        )
    assert poses[0].keys() == poses[1].keys() and len(poses[0]) == 20
    assert all(np.array_equal(poses[0][n], poses[1][n]) for n in poses[0])
    stored = rec.find_image_with_name("0001.jpg").cam_from_world().matrix()
    assert np.allclose(poses[0]["x0001.jpg"], stored, atol=1e-9)


def test_tracking_spreads_its_points_over_the_frame():
    from headfit.recon.sfm_track import _spread

    rng = np.random.default_rng(0)
    # 2000 points crowded in one corner, 100 spread over the rest of the frame
    xy = np.r_[rng.uniform(0, 100, (2000, 2)), rng.uniform(0, 1000, (100, 2))]
    keep = _spread(xy, 300, seed=5)
    assert len(keep) == 300 and len(set(keep.tolist())) == 300
    assert np.array_equal(keep, _spread(xy, 300, seed=5))  # seeded
    # a uniform subset would keep about 14 of the 100; the grid keeps most of them
    assert (keep >= 2000).sum() >= 50
    assert np.array_equal(_spread(xy[:200], 300, seed=5), np.arange(200))


def test_tracking_names_an_unreadable_frame(tmp_path):
    from headfit.recon.sfm_track import _Frames

    (tmp_path / "0001.jpg").write_bytes(b"not a jpeg")
    with pytest.raises(HeadfitError, match="0001.jpg.*cannot be read as an image"):
        _Frames(tmp_path, 640).get("0001.jpg")


def test_opencv_sift_follows_colmaps_pixel_convention(tmp_path):
    """Keypoints in frame pixels with centres at +0.5: the same texture at twice the
    size, shrunk back for SIFT, gives keypoints at twice the coordinates; descriptors
    are RootSIFT bytes of norm 512."""
    from headfit.recon.sift import sift_features

    rng = np.random.default_rng(3)
    small = cv2.GaussianBlur(rng.uniform(0, 255, (240, 320)).astype(np.float32), (0, 0), 2.0)
    small = cv2.normalize(small, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    big = cv2.resize(small, (640, 480), interpolation=cv2.INTER_CUBIC)
    cv2.imwrite(str(tmp_path / "small.png"), small)
    cv2.imwrite(str(tmp_path / "big.png"), big)
    kp1, d1 = sift_features(tmp_path / "small.png", 320, 500)
    kp2, d2 = sift_features(tmp_path / "big.png", 320, 500)
    assert 100 <= len(kp1) <= 500 and kp1.dtype == np.float32 and d1.dtype == np.uint8
    norm = np.linalg.norm(d1.astype(float), axis=1)
    assert np.all(np.abs(norm - 512) < 12)
    m = cv2.BFMatcher(cv2.NORM_L2, crossCheck=True).match(
        d1.astype(np.float32), d2.astype(np.float32)
    )
    a = np.array([kp1[x.queryIdx, :2] for x in m])
    b = np.array([kp2[x.trainIdx, :2] for x in m])
    good = np.linalg.norm(b - 2 * a, axis=1) < 2
    assert good.mean() > 0.8
    assert np.abs(np.median(b[good] - 2 * a[good], axis=0)).max() < 0.1
    # keypoints come out at full size even when SIFT ran on the shrunk frame
    assert kp2[:, 0].max() > 400


def _first_frames(video, out: Path, n: int) -> None:
    """The fixture video's first `n` frames, framed, into `out`."""
    meta = read_json(video["out"] / "frames.json")
    meta["frames"] = meta["frames"][:n]
    (out / "frames").mkdir(parents=True)
    for f in meta["frames"]:
        shutil.copy(video["out"] / "frames" / f["file"], out / "frames" / f["file"])
    (out / "frames.json").write_text(json.dumps(meta))


def test_sfm_resumes_from_the_database(video, tmp_path):
    """A run stopped after features (as a kill would) is resumed without re-extracting
    (the full resumed run is the `video` fixture's own path through the same code)."""
    out = tmp_path / "video"
    # the first 15 frames: resuming does not depend on how many there are
    _first_frames(video, out, 15)
    first = sfm.run(out / "frames", out / "sfm", SFM, stop_after="features")
    assert first == {"stopped_after": "features", "features_extracted": 15}
    assert not (out / "sfm" / "summary.json").exists()
    db = pycolmap.Database.open(str(out / "sfm" / "database.db"))
    before = {im.name: db.read_keypoints(im.image_id).copy() for im in db.read_all_images()}
    db.close()
    second = sfm.run(out / "frames", out / "sfm", SFM, stop_after="matches")
    assert second == {"stopped_after": "matches", "features_extracted": 0}
    db = pycolmap.Database.open(str(out / "sfm" / "database.db"))
    after = {im.name: db.read_keypoints(im.image_id) for im in db.read_all_images()}
    db.close()
    assert before.keys() == after.keys()
    assert all(np.array_equal(before[k], after[k]) for k in before)
    # other feature settings: yesterday's features are not mapped, the database starts over
    third = sfm.run(
        out / "frames", out / "sfm", replace(SFM, max_num_features=300), stop_after="features"
    )
    assert third == {"stopped_after": "features", "features_extracted": 15}
    assert read_json(out / "sfm" / "database.json")["max_num_features"] == 300


def test_a_dark_photo_keeps_its_features_when_stretched(tmp_path):
    """SIFT's threshold is absolute: a frame at half its exposure loses features,
    which the stretch to its own white point gives back (descriptors are normalised)."""
    from headfit.recon.sift import sift_features, stretched

    rng = np.random.default_rng(5)
    tex = cv2.GaussianBlur(rng.uniform(0, 255, (480, 640)).astype(np.float32), (0, 0), 1.5)
    tex = cv2.normalize(tex, None, 90, 170, cv2.NORM_MINMAX)  # low contrast, as marble or skin
    cv2.imwrite(str(tmp_path / "shot.png"), tex.astype(np.uint8))
    cv2.imwrite(str(tmp_path / "dark.png"), (0.45 * tex).astype(np.uint8))
    n_shot = len(sift_features(tmp_path / "shot.png", 640, 4000)[0])
    n_dark = len(sift_features(tmp_path / "dark.png", 640, 4000)[0])
    n_back = len(sift_features(tmp_path / "dark.png", 640, 4000, stretch=True)[0])
    assert n_dark < 0.7 * n_shot and n_back > 0.9 * n_shot, (n_shot, n_dark, n_back)
    dark = cv2.imread(str(tmp_path / "dark.png"), cv2.IMREAD_GRAYSCALE)
    assert np.percentile(stretched(dark), 99.5) >= 254
    assert np.array_equal(stretched(np.full((4, 4), 255, np.uint8)), np.full((4, 4), 255))


def test_dense_mesh_and_silhouettes_match_the_true_head(video):
    out = video["out"]
    s = dense_stage.run(
        out / "frames", out / "sfm", out / "dense", DENSE, ground_truth=video["synth"]
    )
    assert s["depth_maps_computed"] == s["n_depth_maps"] == 30
    assert len(list((out / "dense" / "depth").glob("*.npz"))) == 30
    # 480 px depth maps from 60 frames here; the benchmark's 640 px from 250 do better
    assert s["truth_mesh_raw"]["mean_error_mm"] <= 2.0
    # 30 depth maps 12 degrees apart leave the top and the chin thin (0.77 measured);
    # the benchmark's 60 of 250 frames reach 0.96
    assert s["truth_mesh_raw"]["completeness_5mm"] >= 0.7
    m = mesh.run(
        out / "dense" / "mesh_raw.ply",
        out / "mesh" / "G.ply",
        mesh.MeshConfig(),
        sfm_dir=out / "sfm",
        frames_meta=out / "frames.json",
        ground_truth=video["synth"],
    )
    assert m["truth"]["mean_error_mm"] <= 2.0
    assert m["faces"] >= 2000

    # resume: a rerun reuses every depth map; without the visual hull (the
    # samples alone) G's top is no more complete and no more accurate
    plain = replace(DENSE, hull_fill="none")
    again = dense_stage.run(
        out / "frames", out / "sfm", out / "dense", plain, ground_truth=video["synth"]
    )
    assert again["depth_maps_computed"] == 0
    with_hull, without = s["truth_mesh_raw"], again["truth_mesh_raw"]
    # 60 frames 6 degrees apart leave a hole on top that the hull fills (measured:
    # 2104 hull points, top 0.90 -> 1.00, mean error 1.48 -> 1.40 mm)
    assert s["hull"]["views"] == 24 and s["hull"]["points"] >= 500
    assert again["hull"]["fill"] == "none" and again["hull"]["points"] == 0
    assert with_hull["completeness_top_5mm"] >= without["completeness_top_5mm"] + 0.05
    assert with_hull["mean_error_mm"] <= 1.05 * without["mean_error_mm"]

    cover = silhouettes.run(
        out / "mesh" / "G.ply",
        out / "sfm",
        out / "silhouettes",
        threads=2,
        cfg=SilhouetteConfig(refine="none"),  # G's own masks; refined ones below
    )
    registered = read_json(out / "sfm" / "summary.json")["registered"]
    assert len(cover) == len(list((out / "silhouettes").glob("*.png"))) == registered
    # The true head, seen with the true camera, lies inside G's mask (G adds the torso).
    truth = synth.load_truth(video["synth"])
    tv, tf = read_mesh(video["synth"] / "truth" / "mesh.ply")
    K = np.array(truth["intrinsics"]["K"])
    for f in truth["frames"][::15]:
        m4 = np.array(f["cam_from_world"])
        cam = Camera.pinhole(K, 960, 540, m4[:3, :3], m4[:3, 3])
        scene = Scene(threads=1)
        scene.add(tv, tf)
        head = np.isfinite(np.asarray(scene.cast(cam.pixel_rays())["t_hit"]))
        png = out / "silhouettes" / f"{f['index']:04d}.png"
        if not png.is_file():
            continue  # an unregistered frame
        sil = cv2.imread(str(png), 0) > 0
        # G has holes where no depth map agreed (completeness ~0.8 in this sparse set-up)
        assert (sil & head).sum() / head.sum() >= 0.6
    # The coarse-plus-edge cast equals casting every pixel at full resolution.
    gv, gf = read_mesh(out / "mesh" / "G.ply")
    scene = render.make_scene(gv, gf, threads=2)
    rec = cameras.load_model(out / "sfm")
    im = next(iter(rec.images.values()))
    cam = cameras.camera_of(rec, im)
    u, v = np.meshgrid(np.arange(cam.width) + 0.5, np.arange(cam.height) + 0.5)
    full = scene.occluded(cam.rays(np.c_[u.ravel(), v.ravel()])).reshape(v.shape)
    fast = render.silhouette(scene, cam) > 0
    assert (full != fast).mean() < 1e-3

    # refine: image (the default; frames/ beside sfm/) moves G's mask onto the
    # head's outline in the frame near the rims of G's holes: it holds
    # more of the true head than G's own mask, and spills little onto the room
    # above the chin (below it G's torso is not in the true head's mask)
    picked = {f"{f['index']:04d}.jpg": f for f in truth["frames"][::10]}
    picked = {
        n: f for n, f in picked.items() if (out / "silhouettes" / n).with_suffix(".png").is_file()
    }
    silhouettes.run(
        out / "mesh" / "G.ply", out / "sfm", out / "refined", threads=2, frames=sorted(picked)
    )
    summary = read_json(out / "refined" / "silhouettes.json")
    assert sum(r["refined"] for r in summary["refined"].values()) >= len(picked) - 1
    recall = {"G": [], "refined": []}
    spill = {"G": [], "refined": []}
    for name, f in picked.items():
        m4 = np.array(f["cam_from_world"])
        cam = Camera.pinhole(K, 960, 540, m4[:3, :3], m4[:3, 3])
        scene = Scene(threads=1)
        scene.add(tv, tf)
        head = np.isfinite(np.asarray(scene.cast(cam.pixel_rays())["t_hit"]))
        for kind, folder in (("G", "silhouettes"), ("refined", "refined")):
            sil = cv2.imread(str(out / folder / name.replace(".jpg", ".png")), 0) > 0
            recall[kind].append((sil & head).sum() / head.sum())
            rows = np.nonzero(head.any(axis=1))[0]
            upper = np.zeros_like(head)
            upper[: (rows.min() + rows.max()) // 2] = True
            spill[kind].append((sil & ~head & upper).sum() / head.sum())
    # G here has its top filled by the visual hull already: the cut loses nothing
    # (its gain over a holed G: tests/test_segment.py)
    assert np.mean(recall["refined"]) >= np.mean(recall["G"])
    assert np.mean(recall["refined"]) >= 0.95
    # G's own mask spills up to 2.8% of the head above the truth (3.3% without the
    # hull, measured): the cut adds none of its own
    assert max(spill["G"]) < 0.04
    assert all(r <= g + 0.002 for r, g in zip(spill["refined"], spill["G"], strict=True))


def _write_colmap_array(path: Path, arr: np.ndarray) -> None:
    """COLMAP's dense array format: "width&height&channels&", float32, column-major."""
    a = arr if arr.ndim == 3 else arr[:, :, None]
    h, w, c = a.shape
    data = a.transpose(1, 0, 2).astype(np.float32).ravel(order="F")
    path.write_bytes(f"{w}&{h}&{c}&".encode() + data.tobytes())


def test_colmap_dense_arrays_and_patch_match_config(tmp_path):
    from headfit.recon.dense_cuda import read_colmap_array, write_patch_match_config

    rng = np.random.default_rng(0)
    depth = rng.uniform(1, 2, (3, 5)).astype(np.float32)  # not square: catches a transpose
    _write_colmap_array(tmp_path / "d.bin", depth)
    np.testing.assert_array_equal(read_colmap_array(tmp_path / "d.bin"), depth)
    normals = rng.normal(size=(4, 6, 3)).astype(np.float32)
    _write_colmap_array(tmp_path / "n.bin", normals)
    np.testing.assert_array_equal(read_colmap_array(tmp_path / "n.bin"), normals)
    (tmp_path / "bad.bin").write_bytes(b"5&3&1&" + b"\0" * 8)
    with pytest.raises(HeadfitError, match="holds 8 bytes of data, its header says 5x3x1"):
        read_colmap_array(tmp_path / "bad.bin")
    write_patch_match_config(tmp_path / "pm.cfg", {"a.jpg": ["b.jpg", "c.jpg"], "b.jpg": ["a.jpg"]})
    assert (tmp_path / "pm.cfg").read_text() == "a.jpg\nb.jpg, c.jpg\nb.jpg\na.jpg\n"


def test_dense_cuda_backend_around_patch_match(video, tmp_path, monkeypatch):
    """The CUDA path up to and after PatchMatch, on a CPU: the undistortion, the
    config, reading the maps back and fusing them. PatchMatch itself (CUDA only) is
    stood in for by depth maps cast from the true head, written as COLMAP writes
    them; G must then lie on the true head. Without CUDA the backend says so."""

    from headfit.recon.truth import reconstruction_poses

    out = video["out"]
    cfg = dense.DenseConfig(backend="cuda", work_max_side=480, n_refs=20, threads=2)
    with pytest.raises(HeadfitError, match="pycolmap-cuda12"):
        dense_stage.run(out / "frames", out / "sfm", tmp_path / "none", cfg)

    rec = cameras.load_model(out / "sfm")
    sim = truth_similarity(
        reconstruction_poses(rec), read_json(out / "frames.json"), video["synth"]
    )
    tv, tf = read_mesh(video["synth"] / "truth" / "mesh.ply")
    v_sfm = ((tv - sim.t) @ sim.R) / sim.s
    scene = render.make_scene(v_sfm, tf, threads=1)
    ran = []

    def cast_true_depths(workspace, options=None, **_):
        ws = Path(workspace)
        lines = (ws / "stereo" / "patch-match.cfg").read_text().splitlines()
        urec = pycolmap.Reconstruction(str(ws / "sparse"))
        for name in lines[0::2]:
            im = urec.find_image_with_name(name)
            cam = urec.cameras[im.camera_id]
            assert cam.model.name == "PINHOLE" and max(cam.width, cam.height) <= 480
            u, v = np.meshgrid(np.arange(cam.width) + 0.5, np.arange(cam.height) + 0.5)
            d_cam = np.c_[
                (u.ravel() - cam.params[2]) / cam.params[0],
                (v.ravel() - cam.params[3]) / cam.params[1],
                np.ones(u.size),
            ]
            m = im.cam_from_world().matrix()
            R, t = m[:, :3], m[:, 3]
            origin = -R.T @ t
            rays = np.c_[np.broadcast_to(origin, d_cam.shape), d_cam @ R].astype(np.float32)
            hit = scene.cast(rays)["t_hit"]
            depth = np.where(np.isfinite(hit), hit, 0).reshape(cam.height, cam.width)
            _write_colmap_array(ws / "stereo" / "depth_maps" / f"{name}.geometric.bin", depth)
            ran.append(name)

    monkeypatch.setattr(pycolmap, "has_cuda", True)
    monkeypatch.setattr(pycolmap, "patch_match_stereo", cast_true_depths)
    s = dense_stage.run(
        out / "frames", out / "sfm", tmp_path / "dense", cfg, ground_truth=video["synth"]
    )
    assert s["backend"] == "cuda" and s["n_depth_maps"] == len(ran) == 20
    assert (tmp_path / "dense" / "patchmatch" / "sparse" / "images.bin").is_file()
    assert s["truth_mesh_raw"]["mean_error_mm"] <= 1.0  # the TSDF's voxels, about 1.7 mm
    assert s["truth_mesh_raw"]["completeness_5mm"] >= 0.8
    # a rerun finds every map and runs nothing
    ran.clear()
    again = dense_stage.run(out / "frames", out / "sfm", tmp_path / "dense", cfg)
    assert again["depth_maps_computed"] == 0 and ran == []
    # a map cut short (a killed PatchMatch) is computed again
    one = next((tmp_path / "dense" / "patchmatch" / "stereo" / "depth_maps").glob("*.bin"))
    one.write_bytes(one.read_bytes()[:1000])
    again = dense_stage.run(out / "frames", out / "sfm", tmp_path / "dense", cfg)
    assert again["depth_maps_computed"] == len(ran) == 20


def test_mesh_keeps_the_largest_component_and_drops_long_edges():
    import trimesh

    big = trimesh.creation.icosphere(subdivisions=4, radius=100.0)
    small = trimesh.creation.icosphere(subdivisions=3, radius=10.0)
    small.vertices += [300.0, 0, 0]
    v = np.vstack([big.vertices, small.vertices])
    f = np.vstack([big.faces, small.faces + len(big.vertices)])
    gv, gf, stats = mesh.filter_mesh(v, f, mesh.MeshConfig(smooth_iterations=0))
    assert len(gf) == len(big.faces)
    assert np.abs(np.linalg.norm(gv, axis=1) - 100).max() < 1e-6
    # a spike: one far vertex pulled out makes its faces' edges long
    v2 = big.vertices.copy()
    v2[0] *= 3
    gv, gf, stats = mesh.filter_mesh(
        v2, big.faces, mesh.MeshConfig(smooth_iterations=0, max_hole_edges=0)
    )
    assert stats["long_edge_faces_removed"] >= 5
    assert np.linalg.norm(gv, axis=1).max() < 101
    with pytest.raises(HeadfitError, match="no faces"):
        mesh.filter_mesh(v, np.zeros((0, 3), int), mesh.MeshConfig())


def test_mesh_keeps_patches_near_the_head_and_drops_far_ones():
    import trimesh

    big = trimesh.creation.icosphere(subdivisions=4, radius=100.0)
    edge = mesh.median_edge(big.vertices, big.faces)
    near = trimesh.creation.icosphere(subdivisions=2, radius=10.0)
    near.vertices += [0, 100.0 + 10 + 2 * edge, 0]  # 2 median edges above the top
    far = trimesh.creation.icosphere(subdivisions=2, radius=10.0)
    far.vertices += [0, 100.0 + 10 + 8 * edge, 0]
    parts = [big, near, far]
    offs = np.cumsum([0] + [len(p.vertices) for p in parts])
    v = np.vstack([p.vertices for p in parts])
    f = np.vstack([p.faces + o for p, o in zip(parts, offs, strict=False)])
    keep = mesh.head_components(v, f, 4 * edge, 10)
    assert keep.sum() == len(big.faces) + len(near.faces)
    assert not keep[-len(far.faces) :].any()
    assert mesh.head_components(v, f, 0.0, 10).sum() == len(big.faces)
    gv, gf, _ = mesh.filter_mesh(v, f, mesh.MeshConfig(smooth_iterations=0))
    assert len(gf) == len(big.faces) + len(near.faces)
    gv, gf, _ = mesh.filter_mesh(v, f, mesh.MeshConfig(smooth_iterations=0, patch_gap_edges=0))
    assert len(gf) == len(big.faces)


def test_mesh_rejects_a_tiny_g(tmp_path):
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=1)
    write_ply(tmp_path / "raw.ply", s.vertices, s.faces)
    r = run_cli("mesh", "--mesh-raw", str(tmp_path / "raw.ply"), "--out", str(tmp_path / "G.ply"))
    assert r.returncode == 2
    assert "raw.ply" in r.stderr and "min_faces" in r.stderr
    assert not (tmp_path / "G.ply").exists()


def test_sfm_errors_name_the_problem(tmp_path):
    frames = tmp_path / "v" / "frames"
    frames.mkdir(parents=True)
    meta = {"frames": []}
    for i in range(12):  # blank frames: no texture at all
        cv2.imwrite(str(frames / f"{i:04d}.jpg"), np.full((240, 320, 3), 128, np.uint8))
        meta["frames"].append({"file": f"{i:04d}.jpg", "width": 320, "height": 240})
    (tmp_path / "v" / "frames.json").write_text(json.dumps(meta))
    with pytest.raises(HeadfitError, match="too little texture"):
        sfm.run(frames, tmp_path / "v" / "sfm", SFM, video="s1/v1")
    assert not (tmp_path / "v" / "sfm" / "summary.json").exists()
    meta["frames"] = meta["frames"][:2]
    (tmp_path / "v" / "frames.json").write_text(json.dumps(meta))
    with pytest.raises(HeadfitError, match="2 frames: SfM needs at least 3"):
        sfm.run(frames, tmp_path / "v" / "sfm2", SFM)


def _image_folder(video, tmp_path) -> tuple[Path, dict]:
    """The video's frames as a photo folder with camera-like names, framed again."""
    photos = tmp_path / "photos"
    photos.mkdir()
    for p in sorted((video["out"] / "frames").glob("*.jpg")):
        shutil.copy(p, photos / f"IMG_{int(p.stem):04d}.jpg")
    r = run_cli(
        "frames", "--input", str(photos), "--out-dir", str(tmp_path / "v"), "--n-frames", "60"
    )
    assert r.returncode == 0, r.stderr
    return photos, read_json(tmp_path / "v" / "frames.json")


def test_import_colmap_text_model(video, tmp_path):
    _, meta = _image_folder(video, tmp_path)
    truth = synth.load_truth(video["synth"])
    K = np.array(truth["intrinsics"]["K"])
    model = tmp_path / "colmap" / "sparse" / "0"
    model.mkdir(parents=True)
    (model / "cameras.txt").write_text(
        f"1 PINHOLE 960 540 {K[0, 0]} {K[1, 1]} {K[0, 2]} {K[1, 2]}\n"
    )
    lines = []
    for f in truth["frames"][:50]:  # the last 10 frames are "unregistered"
        m = np.array(f["cam_from_world"])
        q = pycolmap.Rotation3d(m[:3, :3]).quat  # x y z w
        t = m[:3, 3]
        lines.append(
            f"{f['index'] + 1} {q[3]} {q[0]} {q[1]} {q[2]} {t[0]} {t[1]} {t[2]} 1 "
            f"IMG_{f['index']:04d}.jpg\n\n"
        )
    (model / "images.txt").write_text("".join(lines))
    (model / "points3D.txt").write_text("")
    s = recon_import.run(
        f"colmap:{tmp_path / 'colmap'}",
        tmp_path / "v" / "frames.json",
        tmp_path / "v" / "sfm",
        ground_truth=video["synth"],
    )
    assert s["registered"] == 50 and s["registered_fraction"] == pytest.approx(50 / 60, abs=1e-4)
    assert s["truth"]["centre_error_max_mm"] < 1e-3
    assert s["truth"]["rotation_error_max_deg"] < 1e-3
    rec = cameras.load_model(tmp_path / "v" / "sfm")
    assert sorted(im.name for im in rec.images.values())[:2] == ["0000.jpg", "0001.jpg"]


def test_import_meshroom_sfm_and_mesh(video, tmp_path):
    _, meta = _image_folder(video, tmp_path)
    truth = synth.load_truth(video["synth"])
    K = np.array(truth["intrinsics"]["K"])
    mr = tmp_path / "MeshroomCache"
    (mr / "Texturing").mkdir(parents=True)
    views, poses = [], []
    for f in truth["frames"]:
        m = np.array(f["cam_from_world"])
        R_c2w, C = m[:3, :3].T, -m[:3, :3].T @ m[:3, 3]
        views.append(
            {
                "viewId": str(100 + f["index"]),
                "poseId": str(100 + f["index"]),
                "intrinsicId": "7",
                "path": f"/home/u/photos/IMG_{f['index']:04d}.jpg",
                "width": "960",
                "height": "540",
            }
        )
        poses.append(
            {
                "poseId": str(100 + f["index"]),
                "pose": {
                    "transform": {
                        "rotation": [str(x) for x in R_c2w.ravel()],
                        "center": [str(x) for x in C],
                    },
                    "locked": "0",
                },
            }
        )
    intr = {
        "intrinsicId": "7",
        "width": "960",
        "height": "540",
        "type": "radial3",
        "sensorWidth": "36",
        "focalLength": str(K[0, 0] * 36 / 960),
        "principalPoint": [str(K[0, 2] - 480), str(K[1, 2] - 270)],
        "distortionParams": ["0", "0", "0"],
    }
    (mr / "cameras.sfm").write_text(
        json.dumps(
            {"version": ["1", "2", "4"], "views": views, "intrinsics": [intr], "poses": poses}
        )
    )
    tv, tf = read_mesh(video["synth"] / "truth" / "mesh.ply")
    with open(mr / "Texturing" / "texturedMesh.obj", "w") as fh:
        fh.writelines(f"v {x} {y} {z}\n" for x, y, z in tv)
        fh.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in tf)
    s = recon_import.run(
        f"meshroom:{mr}",
        tmp_path / "v" / "frames.json",
        tmp_path / "v" / "sfm",
        tmp_path / "v" / "dense",
        ground_truth=video["synth"],
    )
    assert s["registered"] == 60
    assert s["truth"]["centre_error_max_mm"] < 1e-3
    cam = next(iter(cameras.load_model(tmp_path / "v" / "sfm").cameras.values()))
    np.testing.assert_allclose(cam.calibration_matrix(), K, atol=1e-6)
    gv, gf = read_mesh(tmp_path / "v" / "dense" / "mesh_raw.ply")
    np.testing.assert_allclose(gv, tv, atol=1e-3)
    assert recon_import.has_mesh(f"meshroom:{mr}")
    with pytest.raises(HeadfitError, match="match the sample's frames"):
        bad = tmp_path / "bad"
        bad.mkdir()
        (bad / "cameras.sfm").write_text((mr / "cameras.sfm").read_text().replace("IMG_", "DSC_"))
        recon_import.run(f"meshroom:{bad}", tmp_path / "v" / "frames.json", tmp_path / "v" / "x")


def test_truth_alignment_is_exact_on_true_cameras(video):
    truth = synth.load_truth(video["synth"])
    meta = read_json(video["out"] / "frames.json")
    # true poses moved into an arbitrary "SfM" frame by a known similarity
    T = Similarity(0.01, np.eye(3)[[1, 2, 0]], np.array([1.0, 2.0, 3.0]))
    poses = {}
    for f in truth["frames"]:
        m = np.array(f["cam_from_world"])
        R = m[:3, :3] @ T.R.T
        t = T.s * m[:3, 3] - R @ T.t
        poses[f"{f['index']:04d}.jpg"] = np.vstack([np.c_[R, t], [0, 0, 0, 1]])
    sim = truth_similarity(poses, meta, video["synth"])
    assert sim.s == pytest.approx(1 / T.s)
    np.testing.assert_allclose(sim.R, T.R.T, atol=1e-9)


def test_completeness_over_the_top_of_the_head_counts_a_hole_there(frontal_synth):
    """G's completeness over the top of the head: the true head itself is complete; with
    its top cut away, the top's completeness falls to nothing while the whole head's
    falls by the top's share only."""
    from headfit.recon.truth import surface_errors

    _, out = frontal_synth
    tv, tf = read_mesh(out / "truth" / "mesh.ply")
    same = Similarity(1.0, np.eye(3), np.zeros(3))
    full = surface_errors(tv, tf, same, out)
    assert full["completeness_5mm"] == full["completeness_top_5mm"] == 1.0
    assert full["mean_error_mm"] < 1e-3
    top = tv[:, 1] >= tv[:, 1].max() - 0.35 * np.ptp(tv[:, 0])
    # cut well below the top region, so no face of the rest reaches into it
    cut = tv[:, 1] >= tv[:, 1].max() - 0.35 * np.ptp(tv[:, 0]) - 10.0
    holed = surface_errors(tv, tf[~cut[tf].any(axis=1)], same, out)
    assert holed["completeness_top_5mm"] < 0.05
    share = top.mean()
    assert 0.02 < share < 0.5  # of the vertices (the face is denser)
    assert holed["completeness_5mm"] == pytest.approx(1 - cut.mean(), abs=0.05)


def test_deterministic_sfm_matches_on_one_thread(tmp_path, monkeypatch):
    """COLMAP's CPU matcher on several threads now and then writes other matches for
    a few pairs, so `sfm.deterministic` runs it on one; without it, on `threads`."""
    seen = []

    def fake_matcher(db, matching_options=None, pairing_options=None, **_):
        seen.append((matching_options.num_threads, pairing_options))

    monkeypatch.setattr(pycolmap, "match_sequential", fake_matcher)
    monkeypatch.setattr(pycolmap, "match_image_pairs", fake_matcher)
    names = [f"{i:04d}.jpg" for i in range(40)]
    sfm.match(tmp_path / "database.db", names, sfm.SfmConfig(threads=2), tmp_path, "sequential")
    assert len(seen) == 2 and all(threads == 1 for threads, _ in seen)  # sequential, loops
    assert seen[0][1].num_threads == 1 and not seen[0][1].loop_detection
    seen.clear()
    fast = sfm.SfmConfig(threads=2, deterministic=False)
    sfm.match(tmp_path / "database.db", names, fast, tmp_path, "sequential")
    assert [threads for threads, _ in seen] == [2, 2]


def test_mean_of_smallest_matches_a_partition_for_every_count():
    # the sweep's cost per plane: the mean of the best half of its sources' costs
    rng = np.random.default_rng(3)
    for n in range(1, 7):
        costs = rng.random((n, 9, 11)).astype(np.float32)
        costs[..., 0] = 0.5  # ties
        for k in range(1, n + 1):
            want = np.sort(costs, axis=0)[:k].mean(0)
            got = dense.mean_of_smallest(list(costs), k)
            assert got.dtype == np.float32
            np.testing.assert_allclose(got, want, rtol=1e-6, atol=0)


def _plane_pair(rng, blur: float, contrast: float):
    """A reference and a source view of a fronto-parallel textured plane at depth 10,
    256 px square (disparity 16 px: f * baseline / depth = 320 * 0.5 / 10), the
    texture blurred by `blur` px with grey-level sd `contrast`: views and images."""
    size, disparity = 256, 16
    tex = cv2.GaussianBlur(rng.normal(0, 1, (size, size + disparity)), (0, 0), blur)
    tex = (128 + contrast * tex / tex.std()).astype(np.float32)
    K = np.array([[320.0, 0, size / 2], [0, 320.0, size / 2], [0, 0, 1]])
    ref = dense.View.of("ref", K, np.eye(3), np.zeros(3), size, size, np.zeros(0, np.int64))
    src = dense.View.of("src", K, np.eye(3), np.array([-0.5, 0, 0]), size, size, np.zeros(0))
    return ref, src, tex[:, :size].copy(), tex[:, disparity:].copy()


def test_coarse_sweeps_fill_smooth_texture_the_fine_window_misses():
    """A fronto-parallel plane at depth 10 whose texture varies only slowly (a 7-px
    window sees less grey-level spread than min_texture): the full-size sweep keeps
    few pixels, two coarse levels recover most of them at the true depth."""
    ref, src, ref_img, src_img = _plane_pair(np.random.default_rng(0), 4.0, 2.5)
    cfg = dense.DenseConfig(min_texture=1.5, min_ncc=0.5)
    fine, _ = dense.multiscale_sweep(ref, ref_img, [(src, src_img)], 8.0, 12.0, cfg)
    both, _ = dense.multiscale_sweep(
        ref, ref_img, [(src, src_img)], 8.0, 12.0, dense.DenseConfig(coarse_levels=2)
    )
    inner = np.s_[24:-24, 24:-40]  # away from the borders the source does not cover
    assert (fine[inner] > 0).mean() < 0.2
    filled = both[inner][both[inner] > 0]
    assert len(filled) > 0.8 * fine[inner].size
    assert np.median(np.abs(filled - 10.0)) < 0.1  # 1% of the depth
    # the full-size depths are kept as they were where the fine sweep found them
    assert np.array_equal(both[fine > 0], fine[fine > 0])


def test_a_cropped_sweep_gives_the_full_sweeps_depths_inside_its_box():
    """The sweep on the box holding the ROI's sparse points: the same depths as the
    whole frame's sweep away from the box's edge, and nothing outside it."""
    rng = np.random.default_rng(1)
    size = 256
    ref, src, ref_img, src_img = _plane_pair(rng, 1.0, 20.0)
    cfg = dense.DenseConfig()
    # sparse points on the plane over the pixel box [80, 160) x [60, 140)
    uv = rng.uniform([80, 60], [160, 140], (400, 2))
    pts = np.column_stack([(uv - size / 2) / 320.0 * 10.0, np.full(len(uv), 10.0)])
    assert dense.sweep_window(ref, pts, -1, cfg.window) is None  # the switch
    box = dense.sweep_window(ref, pts, 0.1, cfg.window)
    x0, y0, x1, y1 = box
    # the middle 96% of the points, grown by 10% of 80 px and the window
    assert 80 - 16 < x0 < 80 and 160 < x1 < 160 + 16
    assert 60 - 16 < y0 < 60 and 140 < y1 < 140 + 16
    full, _ = dense.plane_sweep(ref, ref_img, [(src, src_img)], 8.0, 12.0, cfg)
    crop, _ = dense.plane_sweep(
        dense.cropped_view(ref, box), ref_img[y0:y1, x0:x1].copy(), [(src, src_img)], 8.0, 12.0, cfg
    )
    inner = np.s_[y0 + 4 : y1 - 4, x0 + 4 : x1 - 4]  # the window's reach from the edge
    assert (full[inner] > 0).mean() > 0.9
    np.testing.assert_array_equal(crop[4:-4, 4:-4], full[inner])
    # a box that is most of the frame sweeps the whole frame
    assert dense.sweep_window(ref, pts, 2.0, cfg.window) is None


def test_poisson_resolution_does_not_follow_a_stray_sample():
    """G's Poisson cells are a fixed share of the fusion voxel: one sample far from the
    head (it widens the samples' box by 3x) leaves the head's surface as it was;
    over the bounding box alone (poisson_leaf_voxels 0) it coarsens it."""
    rng = np.random.default_rng(2)
    n = rng.normal(size=(40000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    stray_p, stray_n = np.array([[4.0, 0.0, 0.0]]), np.array([[1.0, 0.0, 0.0]])
    voxel = 0.02

    def head_vertices(points, normals, leaf):
        v, f = fusion.fuse_poisson(
            points, normals, voxel, dense.DenseConfig(poisson_leaf_voxels=leaf)
        )
        r = np.linalg.norm(v, axis=1)
        near = np.abs(r - 1) < 0.1
        assert np.abs(r[near] - 1).mean() < 0.2 * voxel  # the sphere, to a fraction of a voxel
        return int(near.sum())

    with_stray = (np.vstack([n, stray_p]), np.vstack([n, stray_n]))
    fixed, fixed_stray = head_vertices(n, n, 1.1), head_vertices(*with_stray, 1.1)
    assert abs(fixed_stray - fixed) < 0.05 * fixed
    box, box_stray = head_vertices(n, n, 0), head_vertices(*with_stray, 0)
    assert box_stray < 0.8 * box  # 37% fewer vertices when written


def test_poisson_grid_sets_the_cell_size_and_caps_the_depth():
    cfg = dense.DenseConfig(poisson_leaf_voxels=1.1)
    box = np.array([[0.0, 0, 0], [2.0, 1.0, 0.5]])  # longest side 2
    # 1.1 x the box spans 200 cells of 0.011: depth 8, the cube 256 cells wide
    assert fusion.poisson_grid(box, 0.01, cfg) == (8, pytest.approx(256 * 0.011 / 2.0))
    # twice the box: 400 cells, depth 9; the cells stay 0.011 wide
    depth, scale = fusion.poisson_grid(2 * box, 0.01, cfg)
    assert depth == 9 and scale * 4.0 == pytest.approx(512 * 0.011)
    # samples spread over a kilometre of SfM units: depth 12 over their box, not 27
    assert fusion.poisson_grid(box * 1e5, 0.01, cfg) == (12, 1.1)
    # no extent, or the switch off: the configured depth over the box
    assert fusion.poisson_grid(np.zeros((5, 3)), 0.01, cfg) == (8, 1.1)
    assert fusion.poisson_grid(box, 0.01, dense.DenseConfig(poisson_leaf_voxels=0)) == (8, 1.1)


def test_silhouette_marks_the_rim_of_a_hole_not_the_outline():
    """A unit sphere with its top cap cut off, seen from the side: the top of its
    silhouette is the hole's rim (RIM), its sides are the outline (255)."""
    import trimesh
    from scipy.spatial import cKDTree

    sphere = trimesh.creation.icosphere(subdivisions=4)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    assert len(render.open_boundary_vertices(f)) == 0
    f = f[v[f].mean(axis=1)[:, 1] < 0.7]  # the cap above y = 0.7 removed
    rim = render.open_boundary_vertices(f)
    assert len(rim) > 10 and np.allclose(v[rim, 1], 0.7, atol=0.1)
    cam = pycolmap.Camera(model="PINHOLE", width=400, height=400, params=[400, 400, 200, 200])
    R, t = np.diag([1.0, -1.0, -1.0]), np.array([0.0, 0.0, 4.0])  # at z = +4, y up
    scene = render.make_scene(v, f, threads=1)
    camera = cameras.Camera("", cam, R, t)
    mask = render.silhouette(scene, camera)
    edges = np.linalg.norm(v[f[:, 1]] - v[f[:, 0]], axis=1)
    marked = render.mark_rims(mask, scene, camera, cKDTree(v[rim]), 3 * np.median(edges))
    assert np.array_equal(marked > 0, mask > 0)  # the same silhouette
    rows = np.nonzero((marked == render.RIM).any(axis=1))[0]
    top = np.nonzero((mask > 0).any(axis=1))[0][0]
    # the rim at y = 0.7 (about 0.7 * 400 / 4 = 70 px above the centre), nowhere else
    assert len(rows) and rows.min() >= top and rows.max() < 200 - 50
    sides = marked[190:210]
    assert not (sides == render.RIM).any() and (sides == 255).any()


def test_depth_maps_resume_only_under_the_same_options_and_cameras(tmp_path):
    K = np.array([[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]])
    view = dense.View.of("0001.jpg", K, np.eye(3), np.zeros(3), 64, 48, np.zeros(0, np.int64))
    depth_dir = tmp_path / "depth"
    dense._forget_stale_maps(depth_dir, dense.DenseConfig())
    path = dense._depth_file(tmp_path, view.name)
    d = np.full((48, 64), 2.0, np.float32)
    dense.save_depth(path, d, np.ones_like(d), view)
    assert np.array_equal(dense._load_fresh(path, view), d)
    # the same frame after SfM moved it: stale
    moved = dense.View.of(view.name, K, np.eye(3), np.array([0.0, 0, 0.1]), 64, 48, view.point_ids)
    assert dense._load_fresh(path, moved) is None
    # the same options keep the maps; another min_ncc discards them
    dense._forget_stale_maps(depth_dir, dense.DenseConfig())
    assert path.is_file()
    dense._forget_stale_maps(depth_dir, dense.DenseConfig(min_ncc=0.6))
    assert not path.is_file()
    assert json.loads((depth_dir / "options.json").read_text())["min_ncc"] == 0.6


def test_sfm_refuses_an_unknown_guided_matching_mode():
    with pytest.raises(HeadfitError, match="photo_guided_matching must be one of never, always"):
        sfm.SfmConfig(photo_guided_matching="sometimes")
    photos = sfm.SfmConfig(photo_guided_matching="always").for_source("images")
    assert photos.guided_matching == "always"
    assert sfm.SfmConfig().for_source("images").guided_matching == "missed"
    assert sfm.SfmConfig().for_source("video").guided_matching == "never"


def test_a_model_that_leaves_frames_out_is_matched_again_guided(video, tmp_path, monkeypatch):
    """`guided_matching: missed`: when the plain matches' model leaves a frame out,
    every pair is matched again, guided, and the guided model is the result; a
    resumed run finds the marker and matches guided from the start."""
    out = tmp_path / "video"
    _first_frames(video, out, 15)
    real_match, real_reconstruct = sfm.match, sfm.reconstruct
    guided_calls: list[bool] = []
    maps: list[int] = []
    lost = []

    def match(*args, **kwargs):
        guided_calls.append(bool(args[5] if len(args) > 5 else kwargs.get("guided", False)))
        return real_match(*args, **kwargs)

    def reconstruct(*args, **kwargs):
        best, tried = real_reconstruct(*args, **kwargs)
        if not lost:  # the plain matches' model loses a frame, as a sparse set's would
            best[0].deregister_frame(next(iter(best[0].reg_frame_ids())))
            lost.append(True)
        maps.append(best[0].num_reg_images())
        return best, tried

    monkeypatch.setattr(sfm, "match", match)
    monkeypatch.setattr(sfm, "reconstruct", reconstruct)
    cfg = replace(SFM, guided_matching="missed")
    first = sfm.run(out / "frames", out / "sfm", cfg)
    assert guided_calls == [False, True] and maps == [14, 15]
    assert first["guided_matching"] is True and first["registered"] == 15
    assert "guided_matching_s" in first["timings"]
    assert [t.get("guided", False) for t in first["mapping_attempts"]][-1] is True
    assert sfm.guided_marker(out / "sfm" / "database.db").exists()
    # resumed: guided matches from the start, one mapping, the same model
    guided_calls.clear()
    maps.clear()
    again = sfm.run(out / "frames", out / "sfm", cfg)
    assert guided_calls == [True] and len(maps) == 1
    assert again["registered"] == 15 and again["points3d"] == first["points3d"]
    # a video's default never matches guided
    assert sfm.SfmConfig().guided_matching == "never"


def _ring(step_deg: float, n: int) -> list[dense.View]:
    """Cameras on a circle of radius 500 around the origin, `step_deg` apart, looking in."""
    views = []
    for i in range(n):
        a = np.radians(i * step_deg)
        eye = 500.0 * np.array([np.sin(a), 0.0, np.cos(a)])
        z = -eye / np.linalg.norm(eye)
        x = np.cross([0.0, 1.0, 0.0], z)
        x /= np.linalg.norm(x)
        R = np.stack([x, np.cross(z, x), z])
        K = np.array([[500.0, 0, 320], [0, 500.0, 180], [0, 0, 1]])
        views.append(dense.View.of(f"{i:04d}.jpg", K, R, -R @ eye, 640, 360, np.zeros(0, np.int64)))
    return views


def test_a_frame_with_few_near_neighbours_takes_sources_further_away():
    """Photos 30 degrees apart have no neighbour within max_angle_deg (25): such a
    frame takes its n_src (4) out to wide_max_angle_deg (40); at the end of an arc
    (one neighbour within 25) too; with two within 25 (18 degrees apart) it keeps
    them; a video's neighbours, a few degrees apart, are chosen as before."""
    roi = dense.Roi(np.zeros(3), 100.0, 500.0)
    cfg = dense.DenseConfig()
    narrow = replace(cfg, wide_max_angle_deg=cfg.max_angle_deg)
    sparse = _ring(30.0, 6)  # an arc of 150 degrees
    assert dense.pick_sources(sparse, 2, roi, narrow) == []
    assert sorted(dense.pick_sources(sparse, 2, roi, cfg)) == [1, 3]
    arc = _ring(18.0, 6)
    assert dense.pick_sources(arc, 0, roi, narrow) == [1]
    assert sorted(dense.pick_sources(arc, 0, roi, cfg)) == [1, 2]
    assert sorted(dense.pick_sources(arc, 3, roi, cfg)) == [2, 4]
    orbit = _ring(1.5, 240)
    for ref in (0, 100):
        assert dense.pick_sources(orbit, ref, roi, cfg) == dense.pick_sources(
            orbit, ref, roi, narrow
        )
    with pytest.raises(HeadfitError, match="wide_max_angle_deg must be >= max_angle_deg"):
        dense.DenseConfig(wide_max_angle_deg=20.0)


def _posed_model(poses: list[np.ndarray]):
    """A pycolmap model of one pinhole camera and a frame per cam_from_world pose."""
    import pycolmap

    rec = pycolmap.Reconstruction()
    cam = pycolmap.Camera(
        model="PINHOLE", width=640, height=480, params=[500.0, 500.0, 320.0, 240.0], camera_id=1
    )
    rec.add_camera_with_trivial_rig(cam)
    for i, P in enumerate(poses):
        image = pycolmap.Image(
            name=f"{i:04d}.jpg", camera_id=1, image_id=i + 1, keypoints=np.zeros((0, 2))
        )
        rec.add_image_with_trivial_frame(
            image, pycolmap.Rigid3d(pycolmap.Rotation3d(P[:3, :3]), P[:3, 3])
        )
    return rec


def test_the_sitter_s_motion_is_what_separates_the_head_s_cameras_from_the_room_s():
    """Cameras on an orbit in the room; the head drifts by a known shift and turn per
    frame; the head's model is those cameras relative to the head, in its own units
    and gauge. `sitter_motion` gives the shift back in the head model's units."""
    from scipy.spatial.transform import Rotation

    from headfit.recon.sfm_head import sitter_motion

    n, dist = 40, 5.0
    room, head = [], []
    k = 0.37  # the head model's units per room unit
    gauge = np.eye(4)
    gauge[:3, :3] = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()
    gauge[:3, 3] = [1.0, 2.0, -0.5]
    shifts = []
    for i in range(n):
        a = 2 * np.pi * i / n
        c = dist * np.array([np.sin(a), 0.1 * np.cos(3 * a), np.cos(a)])
        z = -c / np.linalg.norm(c)
        x = np.cross([0.0, 1.0, 0.0], z)
        x /= np.linalg.norm(x)
        R = np.stack([x, np.cross(z, x), z])
        P = np.eye(4)
        P[:3, :3], P[:3, 3] = R, -R @ c
        room.append(P)
        # the head at frame i, in the room: turned about its centre (the origin), shifted
        M = np.eye(4)
        # faster than the orbit: a drift in step with it (first harmonics) is another
        # orbit's shape to a similarity, which no camera can tell apart
        turn = np.radians(1.5) * np.sin(2 * a) * np.array([0.0, 1.0, 0.0])
        M[:3, :3] = Rotation.from_rotvec(turn).as_matrix()
        M[:3, 3] = 0.04 * np.array([np.sin(3 * a + 0.5), 0.3 * np.cos(2 * a), np.cos(4 * a)])
        shifts.append(M[:3, 3])
        cam_head = P @ M @ np.linalg.inv(gauge)  # head model coordinates -> camera
        cam_head[:3, 3] *= k
        head.append(cam_head)
    shifts = np.array(shifts)
    motion = sitter_motion(_posed_model(room), _posed_model(head), np.zeros(3))
    true_p95 = np.percentile(np.linalg.norm(shifts - shifts.mean(axis=0), axis=1), 95)
    assert motion["frames"] == n
    assert motion["shift_p95"] == pytest.approx(k * true_p95, rel=0.05)
    assert motion["turn_max_deg"] == pytest.approx(1.5, rel=0.05)
    # a head that kept still: nothing moved
    still = [P.copy() for P in room]
    for P in still:
        P[:3, 3] *= k
    quiet = sitter_motion(_posed_model(room), _posed_model(still), np.zeros(3))
    assert quiet["shift_max"] < 1e-9 and quiet["turn_max_deg"] < 1e-6


def test_a_swaying_sitter_gets_cameras_relative_to_the_head(video, tmp_path_factory):
    """A 100-frame 720p orbit of a sitter swaying by 12 mm and 3 degrees: the head's
    own model places the cameras (the room's are off relative to the head by about the
    sway: 12.2 mm on the benchmark's 15 mm sway), and the motion figure finds the sway.
    A still sitter keeps the room's cameras, and says why."""
    still = read_json(video["out"] / "sfm" / "summary.json")["head_frame"]
    assert still["used"] == "room"
    assert "the cameras are the room's" in still["reason"] or "held still" in still["reason"]
    root = tmp_path_factory.mktemp("sway")
    cfg = synth.SynthConfig(
        seed=7, n_frames=100, width=1280, height=720, workers=2, sway_mm=12.0, sway_deg=3.0
    )
    out = _framed_video(root, cfg)
    head = sfm.run(
        out / "frames",
        out / "sfm",
        replace(SFM, max_image_size=1024),
        ground_truth=root / "synth",
    )
    record = head["head_frame"]
    assert record["used"] == "head", record["reason"]
    assert record["registered_keyframes"]["head"] == record["registered_keyframes"]["room"]
    truth = json.loads((root / "synth" / "truth" / "truth.json").read_text())["sway"]
    assert head["truth"]["centre_error_median_mm"] < 0.25 * truth["p95_mm"]
    # the head model's units in mm: the truth alignment's scale. Over this short
    # orbit much of the sway is in step with it, which the similarity between the
    # two models takes for the orbit's shape: the figure is found, and not more
    # than it was (on the benchmark's 250-frame orbits it came within 15%)
    measured = record["motion"]["shift_p95"] * head["truth"]["sim_scale"]
    assert 0.4 * truth["p95_mm"] < measured < 1.3 * truth["p95_mm"], (measured, truth)
    assert record["motion"]["turn_p95_deg"] == pytest.approx(truth["p95_deg"], rel=0.3)
