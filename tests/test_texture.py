"""Texture, scalp map and visit comparison on synthetic captures, whose true albedo
and lesion are known. The fit is replaced by the truth (true mesh, true cameras)
so these tests measure the texture stage alone; `benchmarks/bench_texture.py`
runs it after the real SfM and fit."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import run_cli

from headfit.core.errors import InputError
from headfit.core.geometry import Similarity
from headfit.models.model import MorphableModel, load_model
from headfit.models.uv import texel_grid, uv_layout, xatlas_layout
from headfit.synth import synth
from headfit.texture import scalpmap
from headfit.texture.compare import run as compare
from headfit.texture.texture import (
    TextureConfig,
    edge_weight,
    fit_light,
    onto_g,
    shading,
    solve_gains,
    textured_surface,
)
from headfit.texture.texture import run as texture
from headfit.texture.truth import evaluate

W, H, N = 640, 360, 48


def _capture(root: Path, session: int, lesion: float, **synth_options) -> Path:
    """A synth video at 640x360, its frames as JPEG and a poses.json from the truth."""
    out = root / (f"s{session}" + "".join(f"_{v}" for v in synth_options.values()))
    cfg = synth.SynthConfig(
        seed=2,
        session=session,
        n_frames=N,
        width=W,
        height=H,
        lesion_mm=lesion,
        workers=1,
        **synth_options,
    )
    synth.run(cfg, out / "video")
    frames = out / "frames"
    frames.mkdir()
    cap = cv2.VideoCapture(str(out / "video" / "video.mp4"))
    truth = synth.load_truth(out / "video")
    K = np.array(truth["intrinsics"]["K"])
    poses = {}
    for i, fr in enumerate(truth["frames"]):
        ok, img = cap.read()
        assert ok
        name = f"{i:04d}.jpg"
        cv2.imwrite(str(frames / name), img, [cv2.IMWRITE_JPEG_QUALITY, 95])
        poses[name] = {
            # world = the subject's model space, mm: the true pose is cam_from_world
            "model_to_camera": fr["cam_from_world"],
            "camera": {
                "model": "PINHOLE",
                "width": W,
                "height": H,
                "params": [K[0, 0], K[1, 1], K[0, 2], K[1, 2]],
            },
        }
    (out / "poses.json").write_text(json.dumps({"frames": poses}))
    return out


@pytest.fixture(scope="module")
def visits(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("texture")
    out = {}
    for session, lesion in ((1, 0.0), (2, 15.0)):
        cap = _capture(root, session, lesion)
        texture(
            cap / "video" / "truth" / "mesh.ply",
            cap / "poses.json",
            cap / "frames",
            cap / "texture",
            TextureConfig(size=1024, frame_step=1),
        )
        out[f"s{session}"] = cap
    return out


IDENTITY = Similarity(1.0, np.eye(3), np.zeros(3))


def test_texture_matches_the_true_albedo(visits):
    for cap in visits.values():
        rec = evaluate(
            cap / "texture",
            cap / "video" / "truth" / "mesh.ply",
            cap / "poses.json",
            cap / "video",
            to_truth=IDENTITY,
        )
        # 48 frames: the top of the head, seen only at grazing angles from an
        # orbit at head height, is patchier than with 250 (>= 95% there)
        assert rec["coverage_by_region"]["scalp_top"] >= 0.9
        # At 640x360 a pixel is ~1.7 mm on the head: the skin's sub-millimetre
        # grain is not resolved, which alone costs ~8 levels; the 8-level target
        # holds at 1080p (benchmarks/bench_texture.py).
        assert max(rec["texture"]["mae"]) <= 14.0, rec["texture"]
        # de-lighting matters: the shaded colour is far from the albedo
        assert min(rec["texture_raw"]["mae"]) > 1.5 * max(rec["texture"]["mae"])
        # seams are no more visible than ordinary edges between faces
        assert rec["seam_step"] <= rec["edge_step"] + 1.0
        # the crown, seen edge on by this orbit, is hatched as unseen, never painted
        # with the room's colour (at most 0.5% of it more than 60 levels off)
        crown = rec["scalp_map_crown"]
        assert crown["room_coloured_fraction"] <= 0.005, crown
        assert crown["shown_fraction"] <= crown["painted_fraction_unmarked"]


def _truth_hair_share(cap: Path, smap: dict) -> dict[str, float]:
    """The true hair/skin mask (per model vertex) read at the scalp map's pixels:
    per zone, the hair's share of the pixels the map decided (hair or skin)."""
    from headfit.models.zones import ZONES

    model = load_model("open")
    grid = scalpmap.map_grid(model, smap["zones"].shape[0], float(smap["max_deg"]))
    covered = np.load(cap / "video" / "truth" / "hair.npz")["covered"].astype(float)
    truth = scalpmap.vertex_field(grid, covered, model.faces) > 0.5
    seen = (smap["hair_class"] == 1) | (smap["hair_class"] == 2)
    return {
        n: float(truth[seen & (smap["zones"] == i)].mean() * 100)
        for i, n in enumerate(ZONES)
        if (seen & (smap["zones"] == i)).sum() > 500
    }


def test_hair_coverage_per_zone_against_the_truth(visits, tmp_path_factory):
    """A bald head reads no hair in any zone; a short-haired one reads each zone's
    hair within 12 points of the true mask over what the map decided, and the map,
    its picture and the summary carry the zones."""
    bald = json.loads((visits["s1"] / "texture" / "summary.json").read_text())["scalp_zones"]
    for name, z in bald["zones"].items():
        assert z["hair_pct"] is None or z["hair_pct"] <= 3.0, (name, z)
    cap = _capture(tmp_path_factory.mktemp("haired"), 1, 0.0, hair="short")
    truth = cap / "video" / "truth"
    rec = texture(
        truth / "outer.ply",
        cap / "poses.json",
        cap / "frames",
        cap / "texture",
        TextureConfig(size=1024, frame_step=1),
        skin_mesh=truth / "mesh.ply",
    )
    zones = rec["scalp_zones"]["zones"]
    smap = scalpmap.load(cap / "texture")
    true_share = _truth_hair_share(cap, smap)
    assert {"occipital", "vertex"} <= set(true_share), true_share
    for name, t in true_share.items():
        got = zones[name]["hair_pct"]
        assert got is not None and abs(got - t) <= 12.0, (name, got, t, zones[name])
    assert zones["occipital"]["hair_pct"] >= 90.0
    assert (cap / "texture" / "scalp_hair.png").is_file()
    assert set(np.unique(smap["zones"])) >= {-2, -1, 0, 1, 2, 3, 4, 5}


def test_textured_outputs_load_in_trimesh_and_open3d(visits):
    import open3d as o3d
    import trimesh

    tex = visits["s1"] / "texture"
    mesh = trimesh.load(tex / "head.obj", force="mesh", process=False)
    # trimesh splits vertices along UV seams; the positions are the model's
    assert len(mesh.faces) == 6232
    assert len(np.unique(np.round(mesh.vertices, 4), axis=0)) == 3138
    img = np.asarray(mesh.visual.material.image)
    assert img.shape[:2] == (1024, 1024)
    # a texel looked up through the OBJ's UVs holds the PNG's colour
    uv = mesh.visual.uv
    assert uv.shape == (3138, 2) or len(uv) == len(mesh.vertices)
    o = o3d.io.read_triangle_mesh(str(tex / "head.obj"), True)
    assert o.has_triangle_uvs() and o.has_textures()
    assert len(o.triangle_uvs) == 3 * 6232
    ply = o3d.io.read_triangle_mesh(str(tex / "head_colours.ply"))
    colours = np.asarray(ply.vertex_colors)
    assert colours.shape == (3138, 3) and 0.1 < colours.mean() < 0.9
    summary = json.loads((tex / "summary.json").read_text())
    assert summary["frames_used"] == N and summary["scalp_map_coverage"] >= 0.9


def test_lesion_shows_at_its_place_and_unchanged_skin_does_not(visits, tmp_path):
    s1, s2 = visits["s1"], visits["s2"]
    mesh = [s / "video" / "truth" / "mesh.ply" for s in (s1, s2)]
    rec = compare([s1 / "texture", s2 / "texture"], mesh, ["s1", "s2"], tmp_path / "cmp")
    v = rec["visits"][0]
    lesion = synth.load_truth(s2 / "video")["lesion"]
    assert v["changes"], v
    errs = [
        np.linalg.norm(np.array(c["centroid_mm"]["s2"]) - lesion["centre_mm"]) for c in v["changes"]
    ]
    top = v["changes"][int(np.argmin(errs))]
    assert min(errs) <= 5.0, (errs, v["changes"])
    assert top["mean_difference_luma"] < -10  # the lesion is darker
    # about the right size: its edge is blurred by the 1.7 mm video pixel and the
    # comparison's 2 mm smoothing, which widen a 64-level step by 2-4 mm at the
    # 12-level threshold
    radius = np.sqrt(top["area_mm2"] / np.pi)
    assert 15.0 - 2.0 < radius < 15.0 + 4.0, top
    # outside the lesion the skin did not change: the difference is small
    d = np.load(tmp_path / "cmp" / "diff_s2.npz")
    model = load_model("open")
    grid = scalpmap.map_grid(model, d["valid"].shape[0], 90.0)
    truth2 = synth.load_truth(s2 / "video")
    pts = scalpmap.points(grid, synth.make_subject(_cfg(truth2), model).vertices, model.faces)
    far = np.linalg.norm(pts - lesion["centre_mm"], axis=2) > lesion["radius_mm"] + 8
    sel = d["valid"] & far
    assert sel.mean() > 0.5
    assert np.abs(d["diff_luma"][sel]).mean() <= 6.0
    assert (tmp_path / "cmp" / "compare_s2.png").is_file()
    # hair per zone: a bald pair; the lesion is a patch of darker skin, never
    # mistaken for hair lost or grown beyond the zones' bounds
    zones = v["hair_by_zone"]
    assert len(zones) == 6
    for name, z in zones.items():
        assert z["change_points"] is not None and not z["beyond_bound"], (name, z)
    assert (tmp_path / "cmp" / "hair_change_s2.png").is_file()
    # the subject's page: both visits side by side, the change map and the zones
    html = (tmp_path / "cmp" / "index.html").read_text()
    assert 'data-visit="s1"' in html and 'data-visit="s2"' in html
    for alt in ("scalp map s1", "hair map s1", "scalp map s2", "hair map s2", "hair change s2"):
        assert f'alt="{alt}"' in html
    assert html.count('<tr data-zone="') == 6 and 'class="beyond"' not in html


@pytest.mark.browser
def test_the_subject_page_shows_both_visits_in_a_browser(visits, browser, tmp_path):
    """The subject's page, opened offline in Chromium: both visits' scalp and hair
    maps and the change map load, a row per zone, no console error."""
    from conftest import Page

    s1, s2 = visits["s1"], visits["s2"]
    mesh = [s / "video" / "truth" / "mesh.ply" for s in (s1, s2)]
    compare([s1 / "texture", s2 / "texture"], mesh, ["s1", "s2"], tmp_path / "cmp", subject="syn")
    pg = Page(browser, tmp_path / "cmp" / "index.html")
    page = pg.page
    for alt in ("scalp map s1", "hair map s1", "scalp map s2", "hair map s2", "hair change s2"):
        img = page.locator(f"img[alt='{alt}']")
        assert img.count() == 1, alt
        assert img.evaluate("i => i.complete && i.naturalWidth") > 0, alt
    for visit in ("s1", "s2"):
        assert page.locator(f"[data-visit='{visit}']").count() >= 1
    rows = page.locator("tr[data-zone]")
    assert rows.count() == 6
    assert rows.first.inner_text().startswith("frontal")
    assert page.locator(".beyond").count() == 0  # the bald pair: no zone changed
    assert pg.errors == []


def _cfg(truth: dict) -> synth.SynthConfig:
    c = dict(truth["config"])
    c["distance_mm"] = tuple(c["distance_mm"])
    return synth.SynthConfig(**c)


def test_scalp_map_is_one_grid_for_every_head():
    """A pixel names the same point of the topology whatever the head's shape."""
    model = load_model("open")
    g = scalpmap.map_grid(model, 128, 90.0)
    assert g["region"].sum() > 100 and (g["face"] >= 0).mean() > 0.7
    # the vertex of the head is the centre; the face is at the bottom
    assert g["rho_deg"][64, 64] < 1.5
    pts = scalpmap.points(g, model.mean, model.faces)
    assert np.nanmean(pts[100:, 64, 2]) > np.nanmean(pts[:28, 64, 2]) + 50  # +z at bottom
    other = model.shape(model.sample_alpha(3, sd=2.0))
    p2 = scalpmap.points(g, other, model.faces)
    assert np.isfinite(p2[g["face"] >= 0]).all()


def test_uv_layouts():
    model = load_model("open")
    uv = uv_layout(model)
    assert uv.shape == (len(model.faces), 3, 2) and 0 <= uv.min() and uv.max() <= 1
    # MakeHuman's corner UVs keep their seams: no face spans one
    edge = np.linalg.norm(uv[:, [1, 2, 0]] - uv, axis=2).max(axis=1)
    assert edge.max() < 0.1
    grid = texel_grid(uv, 256)
    idx = grid.index
    f = grid.face.ravel()[idx]
    w = grid.bary.reshape(-1, 3)[idx]
    rec = np.einsum("nk,nkc->nc", w, uv[f])
    rows, cols = np.divmod(idx, 256)
    centre = np.c_[(cols + 0.5) / 256, 1 - (rows + 0.5) / 256]
    err = np.abs(rec - centre).max(axis=1)
    assert np.median(err) < 0.01 / 256  # texel centres inside their face
    assert err.max() < 2.0 / 256  # edge texels clamped into theirs


def test_xatlas_layout_is_computed_once_and_cached(tmp_path):
    base = load_model("open")
    sub = MorphableModel(
        mean=base.mean,
        U=base.U[:, :5],
        eigenvalues=base.eigenvalues[:5],
        faces=base.faces,
        landmark_faces=base.landmark_faces,
        landmark_bary=base.landmark_bary,
        regions=base.regions,
        name="no-uv",
    )
    path = sub.save(tmp_path / "no_uv.npz")
    loaded = load_model(path)
    assert loaded.uv_corner is None
    uv = uv_layout(loaded, path)
    cache = tmp_path / "no_uv.uv.npz"
    assert cache.is_file()
    assert np.array_equal(uv_layout(loaded, path), uv)
    assert np.array_equal(uv, xatlas_layout(base.mean, base.faces))


def test_gains_and_light_are_recovered():
    rng = np.random.default_rng(0)
    n_pts, n_frames = 400, 30
    albedo = rng.uniform(0.3, 0.8, (n_pts, 3))
    gains = rng.uniform(0.8, 1.25, (n_frames, 3))
    gains /= np.median(gains, axis=0)
    idx = np.repeat(np.arange(n_pts), 10)
    frame = rng.integers(0, n_frames, len(idx))
    rgb = albedo[idx] * gains[frame]
    g, colour = solve_gains(idx, frame, rgb, np.ones(len(idx)), n_pts, n_frames)
    assert np.abs(g / gains - 1).max() < 1e-3
    assert np.abs(colour - albedo).max() < 1e-3
    n = rng.normal(size=(5000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    light = {"ambient_share": 0.8, "direction": [0.6, 0.64, 0.48]}
    col = np.array([0.7, 0.5, 0.4]) * shading(n, light)[:, None]
    fit = fit_light(col, n)
    assert np.dot(fit["direction"], light["direction"]) > 0.999
    assert abs(fit["ambient_share"] - 0.8) < 0.02
    # with a fill light at the camera: it goes with each point's viewing cosine
    view_cos = rng.uniform(0.2, 1.0, len(n))
    light = {"ambient_share": 0.9, "direction": [0.6, 0.64, 0.48], "fill_share": 0.5}
    col = np.array([0.7, 0.5, 0.4]) * shading(n, light, view_cos)[:, None]
    fit = fit_light(col, n, view_cos)
    assert np.dot(fit["direction"], light["direction"]) > 0.999
    assert abs(fit["ambient_share"] - 0.9) < 0.03 and abs(fit["fill_share"] - 0.5) < 0.03
    # ignoring the fill leaves an error that the fill term removes
    plain = fit_light(col, n)
    err = np.abs(col / shading(n, plain)[:, None] - col / shading(n, fit, view_cos)[:, None])
    assert err.max() > 0.05


def test_colours_are_taken_on_g_along_the_normal():
    import trimesh

    s_final = trimesh.creation.icosphere(subdivisions=4, radius=100.0)
    g = trimesh.creation.icosphere(subdivisions=5, radius=102.5)
    # a hole in G (a textureless patch SfM did not reconstruct): around +z
    keep = g.triangles_center[:, 2] < 80
    gv, gf = g.vertices, g.faces[keep]
    pts, fid = trimesh.sample.sample_surface_even(s_final, 2000, seed=0)
    nrm = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    moved = onto_g(pts, nrm, gv, gf, max_mm=6.0)
    r = np.linalg.norm(moved, axis=1)
    hole = pts[:, 2] > 90
    assert np.all(np.abs(r[~hole & (pts[:, 2] < 70)] - 102.5) < 0.1)  # moved out onto G
    np.testing.assert_allclose(moved[hole], pts[hole], atol=1e-4)  # no G: stays
    # beyond max_mm G is not taken
    far = onto_g(pts, nrm, gv * 1.1, gf, max_mm=6.0)
    np.testing.assert_allclose(far, pts, atol=1e-4)
    # inwards too: G inside S_final
    inner = onto_g(pts, nrm, gv * 0.95, gf, max_mm=6.0)
    r = np.linalg.norm(inner, axis=1)
    assert np.all(np.abs(r[pts[:, 2] < 70] - 102.5 * 0.95) < 0.1)


def test_g_without_faces_or_transform_is_an_error(tmp_path):
    from headfit.core.meshio import write_ply
    from headfit.texture.texture import g_in_model

    poses = tmp_path / "poses.json"
    poses.write_text(json.dumps({"frames": {}}))
    g = tmp_path / "G.ply"
    write_ply(g, np.zeros((3, 3)), np.zeros((0, 3), np.int64))
    with pytest.raises(InputError, match="no model_to_sfm transform"):
        g_in_model(g, poses)
    poses.write_text(json.dumps({"model_to_sfm": {"matrix": np.eye(4).tolist(), "scale": 1.0}}))
    with pytest.raises(InputError, match=r"G\.ply: (mesh has no vertices|G has no faces)"):
        g_in_model(g, poses)


def test_a_mesh_with_non_finite_vertices_is_an_error_naming_it(tmp_path):
    from headfit.core.meshio import read_mesh, write_ply

    g = tmp_path / "G.ply"
    v = np.eye(3)
    v[1, 2] = np.nan
    write_ply(g, v, np.array([[0, 1, 2]]))
    with pytest.raises(InputError, match=r"G\.ply: 1 of 3 vertices are not finite numbers"):
        read_mesh(g)


def test_views_weigh_less_near_the_outline():
    D = np.full((100, 200), np.inf, np.float32)
    yy, xx = np.mgrid[:100, :200]
    D[(yy - 50) ** 2 + (xx - 100) ** 2 < 40**2] = 500.0  # the head: a disc of radius 40
    # frame 8x the depth map: 1600 px wide; margin 0.01 -> 2 depth pixels
    px = np.array([[800.0, 400.0], [800.0 + 8 * 39.5, 400.0], [800.0 + 8 * 38, 400.0]])
    w = edge_weight(D, px, 1600, 0.01)
    assert w[0] == 1.0 and w[1] < 0.5 and 0.5 < w[2] <= 1.0
    np.testing.assert_array_equal(edge_weight(D, px, 1600, 0.0), 1.0)
    # a view from outside the (shrunk) outline: the floor, 0 when the outline is inset
    out = np.array([[800.0 + 8 * 45, 400.0]])
    assert edge_weight(D, out, 1600, 0.01)[0] == 0.05
    assert edge_weight(D, out, 1600, 0.01, floor=0.0)[0] == 0.0
    assert edge_weight(D, out, 1600, 0.0, floor=0.0)[0] == 0.0


def test_bad_inputs_name_the_file(visits, tmp_path):
    cap = visits["s1"]
    bad = tmp_path / "poses.json"
    bad.write_text(json.dumps({"frames": {}}))
    with pytest.raises(InputError, match="no frame poses"):
        texture(cap / "video" / "truth" / "mesh.ply", bad, cap / "frames", tmp_path / "t")
    other = tmp_path / "cube.ply"
    from headfit.core.meshio import write_ply

    write_ply(other, np.eye(3), np.array([[0, 1, 2]]))
    with pytest.raises(InputError, match="topology"):
        texture(other, cap / "poses.json", cap / "frames", tmp_path / "t")
    assert not (tmp_path / "t").exists()
    # a frame missing, found in a worker process: the error reaches the caller
    frames = tmp_path / "frames"
    frames.mkdir()
    for f in sorted((cap / "frames").iterdir())[1:]:
        (frames / f.name).symlink_to(f)
    with pytest.raises(InputError, match="0000.jpg: frame missing or unreadable"):
        texture(
            cap / "video" / "truth" / "mesh.ply",
            cap / "poses.json",
            frames,
            tmp_path / "t",
            TextureConfig(size=256, threads=2),
        )
    assert not (tmp_path / "t").exists()
    r = run_cli(
        "compare",
        "--texture",
        str(cap / "texture"),
        "--mesh",
        str(cap / "video" / "truth" / "mesh.ply"),
        "--label",
        "s1",
        "--out-dir",
        str(tmp_path / "c"),
        check=False,
    )
    assert r.returncode != 0 and "two or more visits" in r.stderr


def test_a_thin_hair_layer_is_textured_on_the_skin():
    """Under `skin_below_mm` the textured surface is S_final, from twice it S_outer,
    linear between; 0 keeps S_outer."""
    skin = np.zeros((5, 3))
    thick = np.array([0.0, 1.9, 3.0, 4.0, 9.0])  # mm along z
    outer = skin + thick[:, None] * np.array([0.0, 0.0, 1.0])
    surf, share = textured_surface(outer, skin, 2.0)
    np.testing.assert_allclose(share, [0.0, 0.0, 0.5, 1.0, 1.0])
    np.testing.assert_allclose(surf[:, 2], [0.0, 0.0, 1.5, 4.0, 9.0])
    same, share0 = textured_surface(outer, skin, 0.0)
    np.testing.assert_array_equal(same, outer)
    assert (share0 == 1).all()


def test_the_skin_mesh_is_used_and_must_share_the_topology(visits, tmp_path):
    cap = visits["s1"]
    mesh = cap / "video" / "truth" / "mesh.ply"
    from headfit.core.meshio import read_mesh, write_ply

    v, f = read_mesh(mesh)
    cube = tmp_path / "cube.ply"
    write_ply(cube, np.eye(3), np.array([[0, 1, 2]]))
    with pytest.raises(InputError, match="cube.ply: not a mesh of the topology"):
        texture(mesh, cap / "poses.json", cap / "frames", tmp_path / "t", skin_mesh=cube)
    assert not (tmp_path / "t").exists()
    # S_outer 1 mm out everywhere (G's noise): textured on the skin, written as such
    from headfit.core.geometry import vertex_normals

    outer = tmp_path / "outer.ply"
    write_ply(outer, v + vertex_normals(v, f), f)
    rec = texture(
        outer,
        cap / "poses.json",
        cap / "frames",
        tmp_path / "t",
        TextureConfig(size=256, frame_step=4),
        skin_mesh=mesh,
    )
    assert rec["surface_on_skin"] == 1.0 and rec["surface_on_layer"] == 0.0
    sv, sf = read_mesh(tmp_path / "t" / "surface.ply")
    np.testing.assert_allclose(sv, v, atol=1e-4)
    np.testing.assert_array_equal(sf, f)


def test_config_schema_defaults_equal_the_dataclasses():
    import dataclasses

    import yaml

    from headfit.texture.compare import CompareConfig

    root = Path(__file__).resolve().parents[1]
    schema = yaml.safe_load((root / "workflow/schemas/config.schema.yaml").read_text())
    for section, cls in (("texture", TextureConfig), ("compare", CompareConfig)):
        props = schema["properties"][section]["properties"]
        want = {f.name: f.default for f in dataclasses.fields(cls)}
        assert {k: v["default"] for k, v in props.items()} == want, section


def test_the_outline_that_weighs_views_is_s_final_shrunk():
    """A view takes no weight where its ray misses S_final shrunk by
    `outline_inset_mm`: on a sphere of radius 80 mm seen from 500 mm, the outline
    disc shrinks by the inset (to within a depth pixel)."""
    import pycolmap
    import trimesh

    from headfit.core.cameras import Camera
    from headfit.texture.texture import Projector, TextureConfig

    sphere = trimesh.creation.icosphere(subdivisions=5, radius=80.0)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    cam = pycolmap.Camera.create_from_model_name(1, "PINHOLE", 1000.0, 800, 800)
    # model mm -> camera (SfM units = mm here): looking down +z from z = -500
    fp = Camera("f.png", cam, np.eye(3), np.array([0.0, 0.0, 500.0]))
    radius_px = {}
    for inset in (0.0, 3.0, 10.0):
        proj = Projector(v, f, TextureConfig(outline_inset_mm=inset, depth_scale=1.0))
        mask = np.isfinite(proj.outline_depth(fp))
        # the disc's area gives its radius in frame pixels
        radius_px[inset] = float(np.sqrt(mask.sum() / np.pi))

    # a sphere of radius r at distance d projects to f * r / sqrt(d^2 - r^2)
    def expect(r: float) -> float:
        return 1000.0 * r / np.sqrt(500.0**2 - r**2)

    for inset, r in radius_px.items():
        assert r == pytest.approx(expect(80.0 - inset), abs=1.0), inset
    assert np.isfinite(Projector(v, f, TextureConfig(depth_scale=1.0)).depth(fp)).sum() == (
        pytest.approx(np.pi * expect(80.0) ** 2, rel=0.01)
    )


def test_poses_that_are_not_poses_are_refused_naming_the_frame(tmp_path):
    import json

    from headfit.core.errors import InputError
    from headfit.texture.views import load_poses

    cam = {"model": "PINHOLE", "width": 64, "height": 48, "params": [50, 50, 32, 24]}
    good = (np.diag([0.01, 0.01, 0.01, 1.0])).tolist()
    frames = {"0000.jpg": {"model_to_camera": good, "camera": cam}}
    (tmp_path / "poses.json").write_text(json.dumps({"frames": frames}))
    (fp,) = load_poses(tmp_path / "poses.json")
    assert np.allclose(fp.R, np.eye(3)) and fp.name == "0000.jpg"  # the scale divided out
    frames["0001.jpg"] = {"model_to_camera": np.zeros((4, 4)).tolist(), "camera": cam}
    (tmp_path / "poses.json").write_text(json.dumps({"frames": frames}))
    with pytest.raises(InputError, match="frame 0001.jpg: model_to_camera is not a pose"):
        load_poses(tmp_path / "poses.json")
