"""The crown's QC figure and the scalp map's unseen marking, on the model's mean head
seen by cameras placed in the test (model space = SfM space here)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pycolmap
import pytest

from headfit.core.cameras import Camera
from headfit.core.geometry import vertex_normals
from headfit.core.render import look_at
from headfit.evaluate import qc
from headfit.evaluate.crown import (
    CROWN_CAP_DEG,
    crown_region,
    crown_seen_share,
    head_centre,
    squarely_seen_counts,
)
from headfit.models.model import load_model
from headfit.models.uv import uv_layout
from headfit.synth.camera_path import trajectory
from headfit.synth.config import SynthConfig
from headfit.texture import scalpmap


@pytest.fixture(scope="module")
def model():
    return load_model("open")


def _views(model, elevations_deg, n_az: int = 24, dist_mm: float = 550.0) -> list[Camera]:
    cam = pycolmap.Camera.create_from_model_name(1, "SIMPLE_PINHOLE", 900.0, 960, 720)
    c = head_centre(model)
    views = []
    for el in elevations_deg:
        for az in np.linspace(0, 2 * np.pi, n_az, endpoint=False):
            e = np.radians(el)
            d = np.array([np.sin(az) * np.cos(e), np.sin(e), np.cos(az) * np.cos(e)])
            eye = c + dist_mm * d
            R, t = look_at(eye, c)
            views.append(Camera(f"{el}_{az:.2f}", cam, R, t))
    return views


def test_the_crown_is_the_cap_around_the_vertex(model):
    crown = crown_region(model)
    d = model.mean[crown] - head_centre(model)
    angle = np.degrees(np.arccos(d[:, 1] / np.linalg.norm(d, axis=1)))
    assert angle.max() <= CROWN_CAP_DEG and crown.sum() > 20
    assert not (crown & model.regions["face"]).any()  # all of it is scalp


def test_an_eye_level_orbit_leaves_the_crown_unseen_and_a_top_pass_sees_it(model):
    eye_level = _views(model, [-5, 5, 15])
    assert crown_seen_share(model, model.mean, eye_level) < 0.1
    with_top = eye_level + _views(model, [60], n_az=12)
    assert crown_seen_share(model, model.mean, with_top) > 0.95
    # a single view from above is not two views
    assert crown_seen_share(model, model.mean, _views(model, [89], n_az=1)) == 0.0
    # from below, the head hides its own crown
    assert crown_seen_share(model, model.mean, _views(model, [-70], n_az=12)) == 0.0


def test_an_occluder_between_camera_and_crown_hides_it(model):
    crown = crown_region(model)
    pts = model.mean[crown]
    normals = vertex_normals(model.mean, model.faces)[crown]
    above = _views(model, [70], n_az=6)
    clear = squarely_seen_counts(pts, normals, above, model.mean, model.faces)
    assert (clear >= 2).mean() > 0.9
    # a lid 40 mm above the top of the head, covering it
    top = model.mean[:, 1].max() + 40
    c = head_centre(model)
    lid_v = np.array([[c[0] - 400, top, c[2] - 400], [c[0] + 400, top, c[2] - 400]])
    lid_v = np.vstack([lid_v, [[c[0] + 400, top, c[2] + 400], [c[0] - 400, top, c[2] + 400]]])
    v = np.vstack([model.mean, lid_v])
    n = len(model.mean)
    f = np.vstack([model.faces, [[n, n + 1, n + 2], [n, n + 2, n + 3]]])
    hidden = squarely_seen_counts(pts, normals, above, v, f)
    assert hidden.max() == 0


def test_qc_judges_the_crown(model):
    cfg = qc.QcConfig()
    verdict, reasons = qc.judge({"crown_seen_share": 0.03}, cfg)
    assert verdict == "check"
    assert reasons[0]["reason"].startswith("the crown was not filmed from above")
    assert "below qc.min_crown_seen=0.5" in reasons[0]["reason"]
    assert qc.judge({"crown_seen_share": 0.9}, cfg) == ("ok", [])
    with pytest.raises(Exception, match="min_crown_seen"):
        qc.QcConfig(min_crown_seen=1.5)


def test_the_synthetic_top_pass_looks_down_on_the_head():
    K = np.array([[900.0, 0, 480], [0, 900.0, 270], [0, 0, 1]])
    centre = np.zeros(3)
    plain = trajectory(SynthConfig(n_frames=250), centre, K)
    top = trajectory(SynthConfig(n_frames=250, top_pass=0.2), centre, K)
    assert len(top) == 250

    def elevation(cams):
        eyes = np.array([-c.R.T @ c.t for c in cams])
        return np.degrees(np.arcsin(eyes[:, 1] / np.linalg.norm(eyes, axis=1)))

    assert elevation(plain).max() < 25
    assert np.abs(elevation(top)[-25:] - 60).max() < 3  # the circle over the top
    assert np.abs(np.diff(elevation(top))).max() < 5  # it rises smoothly from the orbit
    # every camera of the pass has the top of the head in its frame
    crown_top = np.array([0.0, 110.0, 0.0])
    for cam in top[-50:]:
        x = K @ (cam.R @ crown_top + cam.t)
        assert x[2] > 0 and 0 < x[0] / x[2] < 960 * 2 and 0 < x[1] / x[2] < 540 * 2


def test_the_scalp_map_hatches_what_was_not_seen_squarely(model, tmp_path: Path):
    import cv2

    uv = uv_layout(model, None)
    S = 256
    texture = np.full((S, S, 3), (0.6, 0.4, 0.3), np.float32)
    covered = np.ones((S, S), bool)
    rows = np.arange(S)[:, None].repeat(S, 1)
    squarely = rows < S // 2  # half the texture seen squarely
    smap = scalpmap.scalp_map(model, uv, texture, covered, 128, 90.0, squarely=squarely)
    crown = smap["crown"]
    assert crown.any() and (crown <= smap["on_head"]).all()
    unseen = smap["on_head"] & ~smap["seen_squarely"]
    assert unseen.any() and smap["seen_squarely"].any()
    assert smap["crown_seen_fraction"] == pytest.approx(
        smap["seen_squarely"][crown].mean(), abs=1e-4
    )
    scalpmap.write(tmp_path, smap)
    png = cv2.imread(str(tmp_path / "scalp_map.png"))[..., ::-1] / 255.0
    # the zones' borders and names are drawn over the map: the rest shows it as is
    drawn = np.zeros(png.shape[:2], bool)
    for base in (0.0, 1.0):
        img = np.full(png.shape, base, np.float32)
        over = scalpmap.zone_overlay(img, smap["zones"], smap["on_head"])
        drawn |= np.abs(over - base).max(axis=2) > 0.002
    assert 0.005 < drawn[smap["on_head"]].mean() < 0.2
    hatch = scalpmap.unseen_pattern(png.shape[:2])
    assert np.abs(png[unseen & ~drawn] - hatch[unseen & ~drawn]).max() < 0.01  # hatched
    shown = smap["seen_squarely"] & smap["region"] & ~drawn
    assert np.abs(png[shown] - [0.6, 0.4, 0.3]).max() < 0.01  # seen: the texture's colour
    d = np.load(tmp_path / "scalp_map.npz")
    assert (d["seen_squarely"] == smap["seen_squarely"]).all() and (d["crown"] == crown).all()
