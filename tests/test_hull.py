"""The visual hull that fills the top of G (headfit.recon.hull), on a unit sphere
seen from an orbit around it: the hull's points lie on the sphere, one mask cut too
small is outvoted, and only the missing cap is filled."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import cv2
import numpy as np
import pycolmap
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from headfit.core import render
from headfit.core.cameras import Camera
from headfit.core.errors import HeadfitError
from headfit.recon import hull
from headfit.recon.segment import SilhouetteConfig

W, H, F = 320, 240, 300.0


def orbit(n: int = 24, distance: float = 4.0) -> list[tuple[np.ndarray, np.ndarray]]:
    """(R, t) cam_from_world of `n` cameras around the origin, world y up, elevations
    between -8 and +16 degrees as in the synthetic captures."""
    poses = []
    for i in range(n):
        az = 2 * np.pi * i / n
        el = np.radians(4 + 12 * np.sin(3 * az))
        c = distance * np.array([np.cos(el) * np.sin(az), np.sin(el), np.cos(el) * np.cos(az)])
        z = -c / np.linalg.norm(c)
        x = np.cross(z, [0.0, 1.0, 0.0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)  # image y points down: -up
        R = np.stack([x, y, z])
        poses.append((R, -R @ c))
    return poses


def camera() -> pycolmap.Camera:
    return pycolmap.Camera(model="PINHOLE", width=W, height=H, params=[F, F, W / 2, H / 2])


def sphere(subdivisions: int = 4) -> tuple[np.ndarray, np.ndarray]:
    s = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(s.vertices), np.asarray(s.faces)


def exact_views(poses) -> list[hull.HullView]:
    v, f = sphere()
    scene = render.make_scene(v, f, threads=1)
    cam = camera()
    out = []
    for i, (R, t) in enumerate(poses):
        view = Camera(f"{i:04d}.png", copy.copy(cam), R, t)
        mask = render.silhouette(scene, view)
        out.append(hull.HullView(view, hull.signed_distance(mask)))
    return out


def test_the_hull_of_a_sphere_lies_on_it_with_outward_normals():
    views = exact_views(orbit())
    pts, nrm = hull.hull_points(views, np.full(3, -1.3), np.full(3, 1.3), 0.03, outliers=0)
    top = pts[pts[:, 1] > 0.3]  # the head's top: what the hull is for
    assert len(top) > 500
    r = np.linalg.norm(top, axis=1)
    assert np.abs(r - 1).mean() < 0.01 and np.abs(r - 1).max() < 0.04
    assert (np.sum(nrm[pts[:, 1] > 0.3] * top / r[:, None], axis=1) > 0.95).all()


def test_one_mask_cut_too_small_is_outvoted():
    """A mask with its top third erased would carve the sphere's top away; with one
    outlier allowed the hull stays on the sphere."""
    views = exact_views(orbit())
    sd = views[5].sdf
    rows = np.nonzero((sd > 0).any(axis=1))[0]
    cut = np.where(sd > 0, 0, 255).astype(np.uint8)
    cut[: rows.min() + (rows.max() - rows.min()) // 3] = 255
    views[5].sdf = hull.signed_distance(255 - cut)

    def top_radius(outliers: int) -> float:
        pts, _ = hull.hull_points(views, np.full(3, -1.3), np.full(3, 1.3), 0.03, outliers)
        up = pts[pts[:, 1] > 0.8]
        return float(np.linalg.norm(up, axis=1).min()) if len(up) else 0.0

    assert top_radius(1) > 0.97
    assert top_radius(0) < 0.9  # the intersection alone follows the bad mask


def write_capture(folder: Path, poses) -> pycolmap.Reconstruction:
    """Frames of a whole sphere (skin-coloured, shaded) in front of a textured room,
    and the COLMAP text model of their cameras, read back by pycolmap."""
    v, f = sphere()
    scene = render.make_scene(v, f, threads=1)
    cam = camera()
    frames = folder / "frames"
    frames.mkdir(parents=True)
    rng = np.random.default_rng(0)
    lines = []
    for i, (R, t) in enumerate(poses):
        mask = render.silhouette(scene, Camera("", cam, R, t)) > 0
        room = cv2.GaussianBlur(rng.normal(0, 1, (H, W, 3)), (0, 0), 3)
        img = (np.array([90, 110, 70]) + 25 * room / room.std()).clip(0, 255)
        img[mask] = [150, 170, 215]  # BGR skin
        name = f"{i:04d}.png"
        cv2.imwrite(str(frames / name), img.astype(np.uint8))
        qx, qy, qz, qw = Rotation.from_matrix(R).as_quat()
        lines.append(f"{i + 1} {qw} {qx} {qy} {qz} {t[0]} {t[1]} {t[2]} 1 {name}\n\n")
    model = folder / "sfm"
    model.mkdir()
    (model / "cameras.txt").write_text(f"1 PINHOLE {W} {H} {F} {F} {W / 2} {H / 2}\n")
    (model / "images.txt").write_text("".join(lines))
    (model / "points3D.txt").write_text("")
    rec = pycolmap.Reconstruction(str(model))
    (model / "model").mkdir()
    rec.write_binary(str(model / "model"))  # where the stages read it
    return rec


def capless(rec, folder: Path, voxel: float = 0.02) -> tuple:
    """`hull_samples`' arguments for a Poisson surface that is the sphere without its
    cap above y = 0.6, its vertices as the depth samples, the frames in `folder`."""
    v, f = sphere(5)
    keep = v[f].mean(axis=1)[:, 1] < 0.6
    used, inv = np.unique(f[keep], return_inverse=True)
    mv, mf = v[used], inv.reshape(-1, 3)
    return (mv, mf, mv, rec, folder / "frames", np.zeros(3), voxel, 4 * voxel)


def test_only_the_missing_cap_is_filled_from_the_frames(tmp_path):
    """The Poisson surface is the sphere without its cap above y = 0.6, its samples
    are its vertices; the frames show the whole sphere. The hull fills the cap, on
    the sphere, and adds nothing where the surface has samples."""
    poses = orbit()
    rec = write_capture(tmp_path, poses)
    voxel = 0.02
    args = capless(rec, tmp_path, voxel)
    pts, nrm, stats = hull.hull_samples(*args, hull.HullConfig())
    assert stats["views"] == 24 and stats["refined_views"] >= 20
    assert np.allclose(stats["up"], [0, 1, 0], atol=0.05)
    assert len(pts) > 100
    assert pts[:, 1].min() > 0.6 - 4 * voxel  # only where the samples stop
    r = np.linalg.norm(pts, axis=1)
    assert np.abs(r - 1).mean() < 0.015
    # the cap is covered: every true cap point within two voxels of a hull point
    v, _ = sphere(5)
    cap = v[v[:, 1] > 0.7]
    from scipy.spatial import cKDTree

    assert cKDTree(pts).query(cap)[0].max() < 2 * voxel
    # fewer points than min_points are strays: nothing is filled
    few, _, strays = hull.hull_samples(*args, hull.HullConfig(min_points=len(pts) + 1))
    assert len(few) == 0 and strays["strays"] == len(pts)
    # off: nothing
    none, _, off = hull.hull_samples(*args, hull.HullConfig(fill="none"))
    assert len(none) == 0 and off["points"] == 0


def test_frames_whose_cut_was_not_trusted_are_left_out(tmp_path, monkeypatch):
    """A frame whose cut was not trusted keeps G's mask, holes and all: too small at
    the top, it would carve the cap away. Such frames are left out and named; with
    too few trusted frames left there is no hull at all."""
    rec = write_capture(tmp_path, orbit())
    args = capless(rec, tmp_path)
    real_refine = hull.refine
    calls = []

    def distrust(every: int):
        def refine(frame, mask, cfg):
            calls.append(len(calls))
            if len(calls) % every:
                return real_refine(frame, mask, cfg)
            return mask > 0, {"refined": False, "reason": "the cut changed too much"}

        return refine

    monkeypatch.setattr(hull, "refine", distrust(3))
    pts, _, stats = hull.hull_samples(*args, hull.HullConfig())
    assert stats["dropped_views"] == [f"{i:04d}.png" for i in range(2, 24, 3)]
    assert stats["views"] == 24 - 8 and len(pts) > 100
    assert np.abs(np.linalg.norm(pts, axis=1) - 1).mean() < 0.015  # still on the sphere
    calls.clear()
    monkeypatch.setattr(hull, "refine", distrust(1))  # no frame trusted
    none, _, stats = hull.hull_samples(*args, hull.HullConfig())
    assert len(none) == 0 and stats["views"] == 0 and len(stats["dropped_views"]) == 24
    assert stats["points"] == 0 and "up" not in stats


def test_the_up_direction_survives_rolled_photos():
    poses = orbit()
    R = np.array([p[0] for p in poses])
    centres = np.array([-p[0].T @ p[1] for p in poses])
    roll = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    R[::3] = roll @ R[::3]  # a third of the photos taken in landscape
    assert np.allclose(hull.up_direction(R, centres), [0, 1, 0], atol=0.05)


def test_bad_hull_options_are_refused():
    with pytest.raises(HeadfitError, match="hull_fill"):
        hull.HullConfig(fill="yes")
    with pytest.raises(HeadfitError, match="hull_outliers"):
        hull.HullConfig(outliers=12, views=24)


def test_silhouettes_let_the_frame_decide_where_g_comes_from_the_hull(tmp_path):
    """A whole sphere as G whose cap the dense stage says came from the hull
    (`hull.ply`). `keep`: G's outline stands, no rim; `rims` (the default): the
    cap's edge pixels are rims; `drop`: the cap's faces are left out, so the cap
    is a hole whose rim the frame's outline decides. Both cuts give the sphere."""
    from headfit.core.meshio import read_points, write_ply
    from headfit.recon import silhouettes

    write_capture(tmp_path, orbit(6))
    v, f = sphere()
    write_ply(tmp_path / "G.ply", v, f)
    cap = v[v[:, 1] > 0.8]
    write_ply(tmp_path / "hull.ply", cap, np.zeros((0, 3), np.int32), normals=cap)
    assert np.allclose(read_points(tmp_path / "hull.ply"), cap, atol=1e-6)
    write_ply(tmp_path / "empty.ply", np.zeros((0, 3)), np.zeros((0, 3), np.int32))
    assert read_points(tmp_path / "empty.ply").shape == (0, 3)

    def run(name: str, hull_points, mode: str = "rims", threads: int = 1):
        silhouettes.run(
            tmp_path / "G.ply",
            tmp_path / "sfm",
            tmp_path / name,
            threads=threads,
            hull_points=hull_points,
            cfg=SilhouetteConfig(hull_surface=mode),
        )
        return json.loads((tmp_path / name / "silhouettes.json").read_text())

    plain = run("plain", None)
    assert sum(plain["rim_pixels"].values()) == 0 and plain["hull_faces_removed"] == 0
    assert all(not r["refined"] for r in plain["refined"].values())
    surface = run("keep", tmp_path / "hull.ply", "keep")
    assert sum(surface["rim_pixels"].values()) == 0 and surface["hull_faces_removed"] == 0
    # drop: the faces around the cap's points are gone (about the cap above y = 0.8)
    hole = run("drop", tmp_path / "hull.ply", "drop")
    cap_faces = int((v[f].mean(axis=1)[:, 1] > 0.8).sum())
    assert 0.8 * cap_faces < hole["hull_faces_removed"] < 1.6 * cap_faces
    for name, rec in (("rims", run("rims", tmp_path / "hull.ply")), ("drop", hole)):
        assert all(n > 0 for n in rec["rim_pixels"].values()), name
        assert all(r["refined"] for r in rec["refined"].values()), name
        for frame in rec["frames"]:
            mask = cv2.imread(str(tmp_path / name / frame.replace(".png", ".png")), 0)
            rows = np.nonzero((mask == render.RIM).any(axis=1))[0]
            head = np.nonzero((mask > 0).any(axis=1))[0]
            # the cap's rows only: the top fifth of the sphere's height
            assert rows.max() < head.min() + 0.25 * (head.max() - head.min())
            # the frame's outline is the sphere's: the refined mask is G's within a pixel
            g = cv2.imread(str(tmp_path / "plain" / frame), 0) > 0
            assert ((mask > 0) != g).sum() < 2 * len(head), (name, frame)
    # frames cut on two threads: the same masks, byte for byte
    two = run("rims_two_threads", tmp_path / "hull.ply", threads=2)
    for frame in two["frames"]:
        name = Path(frame).stem + ".png"
        a = (tmp_path / "rims" / name).read_bytes()
        assert a == (tmp_path / "rims_two_threads" / name).read_bytes(), frame


def test_silhouettes_name_a_missing_or_all_covering_hull(tmp_path):
    """A missing hull.ply is named; a hull over all of G leaves nothing to cast
    under `drop`, and says so. Neither leaves a silhouettes folder behind."""
    from headfit.core.errors import InputError
    from headfit.core.meshio import write_ply
    from headfit.recon import silhouettes

    write_capture(tmp_path, orbit(6))
    v, f = sphere()
    write_ply(tmp_path / "G.ply", v, f)
    with pytest.raises(InputError, match="x.ply.*point file not found"):
        silhouettes.run(
            tmp_path / "G.ply", tmp_path / "sfm", tmp_path / "a", hull_points=tmp_path / "x.ply"
        )
    write_ply(tmp_path / "hull.ply", v, np.zeros((0, 3), np.int32), normals=v)
    with pytest.raises(HeadfitError, match="drop leaves no surface to cast"):
        silhouettes.run(
            tmp_path / "G.ply",
            tmp_path / "sfm",
            tmp_path / "b",
            hull_points=tmp_path / "hull.ply",
            cfg=SilhouetteConfig(hull_surface="drop"),
        )
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_bad_silhouette_options_are_refused():
    with pytest.raises(HeadfitError, match="hull_surface must be drop, rims or keep"):
        SilhouetteConfig(hull_surface="yes")


def test_the_dense_schema_defaults_are_the_dataclass():
    import dataclasses

    import yaml

    from headfit.recon.dense import DenseConfig

    root = Path(__file__).resolve().parents[1]
    schema = yaml.safe_load((root / "workflow/schemas/config.schema.yaml").read_text())
    props = schema["properties"]["dense"]["properties"]
    defaults = {f.name: f.default for f in dataclasses.fields(DenseConfig)}
    assert {k for k in defaults if k.startswith("hull_")} <= set(props)
    for key, spec in props.items():
        assert spec["default"] == pytest.approx(defaults[key]), key
    assert DenseConfig().hull == hull.HullConfig()
