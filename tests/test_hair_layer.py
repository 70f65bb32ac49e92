"""The hair layer S_outer: S_final pushed out to G over the scalp."""

from __future__ import annotations

import numpy as np
import pytest

from headfit.core.errors import HeadfitError
from headfit.core.geometry import Similarity, vertex_normals
from headfit.fit.config import FitConfig
from headfit.fit.hair_layer import hair_offsets, outer_surface, scalp_vertices
from headfit.models.model import load_model
from headfit.synth.hair import make_hair

# model mm -> an SfM space of another scale, turned and shifted
T = Similarity(0.01, np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]), np.array([0.3, -0.2, 4.0]))


def _offsets(model, skin, g_mm):
    return hair_offsets(model, skin, T, T.apply(g_mm), model.faces, 120.0, 8, 2.0)


def test_the_layer_finds_the_hair_over_the_skin_and_none_on_the_face():
    model = load_model("open")
    skin = model.mean
    scalp = scalp_vertices(model)
    for style, within in (("short", 1.0), ("bun", 1.5)):
        # G: the true outer surface of synthetic hair over this skin
        hair = make_hair(model, skin, style, "dark", np.random.default_rng(1))
        offsets, record = hair_offsets(
            model, skin, T, T.apply(hair.outer), model.faces, 120.0, 2, 2.0
        )
        assert record["layer"] and (offsets[~scalp] == 0).all() and (offsets >= 0).all()
        err = offsets[hair.covered] - hair.thickness[hair.covered]
        assert np.abs(err).mean() < within, style
        assert record["thickness_max_mm"] == pytest.approx(hair.thickness.max(), rel=0.2)
    # S_outer is S_final along its normals
    out = outer_surface(skin, model.faces, offsets)
    assert np.allclose(out - skin, vertex_normals(skin, model.faces) * offsets[:, None])


def test_the_layer_reaches_past_g_inside_the_hair_and_fills_g_s_holes():
    model = load_model("open")
    skin = model.mean
    hair = make_hair(model, skin, "short", "dark", np.random.default_rng(1))
    n = vertex_normals(skin, model.faces)
    faces = model.faces
    # G: the hair's outer surface, plus a patch of depth noise halfway inside the
    # hair over the top, and a hole in the outer surface at the crown
    top = hair.covered & (skin[:, 1] > np.percentile(skin[:, 1], 85))
    inner = skin + n * (0.5 * hair.thickness)[:, None]
    back = np.argmin(skin[:, 2] - 0.2 * skin[:, 1])  # the back of the crown
    hole = hair.covered & (np.linalg.norm(skin - skin[back], axis=1) < 25.0)
    patch = faces[(top & ~hole)[faces].all(axis=1)]
    outer_faces = faces[~hole[faces].any(axis=1)]
    g = np.concatenate([hair.outer, inner])
    g_faces = np.concatenate([outer_faces, patch + len(skin)])
    offsets, record = hair_offsets(model, skin, T, T.apply(g), g_faces, 120.0, 2, 2.0)
    # the noise inside the hair is passed: over the top the layer is the outer surface
    on = top & ~hole
    assert np.abs(offsets[on] - hair.thickness[on]).mean() < 1.5
    # the hole is filled from its neighbours, not taken for bald skin
    assert hole.sum() >= 3 and record["filled"] >= hole.sum()
    assert np.abs(offsets[hole] - hair.thickness[hole]).mean() < 3.0, offsets[hole]
    assert offsets[hole].min() > 0.5 * hair.thickness[hole].min()


def test_a_bald_head_gets_a_layer_of_nothing_and_a_fragment_no_layer():
    model = load_model("open")
    skin = model.mean
    offsets, record = _offsets(model, skin, skin)
    assert record["layer"] and offsets.mean() < 0.3 and record["share_over_1mm"] < 0.05
    # G of the face alone: the scalp's normals meet nothing
    face = model.faces[model.regions["face"][model.faces].all(axis=1)]
    offsets, record = hair_offsets(model, skin, T, T.apply(skin), face, 120.0, 8, 2.0)
    assert not record["layer"] and (offsets == 0).all()
    assert "G has no scalp over S_final" in record["reason"]
    offsets, record = hair_offsets(
        model, skin, T, T.apply(skin), np.zeros((0, 3), np.int64), 120.0, 8, 2.0
    )
    assert not record["layer"] and "G has no faces" in record["reason"] and not offsets.any()


def test_the_layers_bounds_are_refused_out_of_range():
    with pytest.raises(HeadfitError, match="hair_max_mm must be in"):
        FitConfig(hair_max_mm=0)
    with pytest.raises(HeadfitError, match="hair_spike must be at least 1"):
        FitConfig(hair_smooth=-1)
    with pytest.raises(HeadfitError, match=r"hair_min_mm must be in \[0, 100\] mm, not 150"):
        FitConfig(hair_min_mm=150)
    with pytest.raises(HeadfitError, match="hair_colour_k must be >= 0, not -1"):
        FitConfig(hair_colour_k=-1)
    with pytest.raises(HeadfitError, match="stage2_pose_iterations and stage2_tol_mm"):
        FitConfig(stage2_tol_mm=-0.1)


def test_the_page_shows_s_outer_textured_and_s_final_a_tick_away(tmp_path):
    from headfit.core.meshio import write_ply
    from headfit.evaluate import page

    model = load_model("open")
    scalp = scalp_vertices(model)
    outer = outer_surface(model.mean, model.faces, np.where(scalp, 10.0, 0.0))
    write_ply(tmp_path / "S_final.ply", model.mean, model.faces)
    write_ply(tmp_path / "S_outer.ply", outer, model.faces)
    # without a texture: S_outer itself, whole (the face where it is S_final)
    mesh = page.outer_mesh(tmp_path, None)
    assert len(mesh.faces) == len(model.faces)
    assert np.allclose(mesh.vertices.max(axis=0), outer.max(axis=0))
    skin = page.skin_mesh(tmp_path, "S_final")
    assert mesh.vertices[:, 1].max() > skin.vertices[:, 1].max() + 5  # the hair's 10 mm on top
    glbs = {"S_outer": b"a", "S_final": b"b", "G": b"c"}
    qc = {"verdict": "ok", "reasons": [], "figures": {}}
    html = page.render_html("v", qc, {}, glbs, [], [], "")
    assert 'data-toggle="S_outer" checked' in html and 'data-toggle="G" checked' in html
    assert 'data-toggle="S_final">' in html  # under S_outer: shown when ticked
    assert 'id="scalp"' not in html  # no texture stage: no scalp section
    # the texture stage's scalp map, hair map and zones: shown beside each other
    import json

    import cv2

    tex = tmp_path / "texture"
    tex.mkdir()
    for name in ("scalp_map.png", "scalp_hair.png"):
        cv2.imwrite(str(tex / name), np.full((512, 512, 3), 128, np.uint8))
    zones = {  # as summary.json stores them: sorted by name
        "occipital": {"hair_pct": 99.0, "seen_share": 1.0, "undecided_share": 0.0},
        "frontal": {"hair_pct": 62.4, "seen_share": 0.8, "undecided_share": 0.1},
        "vertex": {"hair_pct": None, "seen_share": 0.0, "undecided_share": None},
    }
    (tex / "summary.json").write_text(json.dumps({"scalp_zones": {"zones": zones, "skin": {}}}))
    html = page.render_html("v", qc, {}, glbs, [], [], "", page.scalp_section(tex))
    assert html.count("data:image/jpeg;base64,") == 2
    assert '<tr data-zone="frontal"><td>frontal</td><td>62%</td><td>80%</td><td>10%</td>' in html
    assert '<tr data-zone="vertex"><td>vertex</td><td>-</td><td>0%</td><td>-</td>' in html
    # the zones in their anatomical order, front to back
    assert html.index('data-zone="frontal"') < html.index('data-zone="vertex"')
    assert html.index('data-zone="vertex"') < html.index('data-zone="occipital"')
