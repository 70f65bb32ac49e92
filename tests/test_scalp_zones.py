"""The scalp's zones on the model, the hair map's colour rule, and hair coverage per
zone."""

from __future__ import annotations

import numpy as np
import pytest

from headfit.core.errors import ConfigError
from headfit.evaluate.coverage import coverage_change
from headfit.models.model import load_model
from headfit.models.zones import NONE, ZONES, ZoneFrame, borders, zone_of, zones_of_model
from headfit.texture import hairmap, scalpmap
from headfit.texture.config import TextureConfig


@pytest.fixture(scope="module")
def model():
    return load_model("open")


def test_zones_cover_the_hair_bearing_scalp_and_leave_the_face(model):
    z = zones_of_model(model)
    counts = {name: int((z == i).sum()) for i, name in enumerate(ZONES)}
    assert all(n >= 8 for n in counts.values()), counts
    r = model.regions
    assert not (z[r["ears"] | r["neck"]] != NONE).any()
    mean = model.mean
    lm = model.landmarks(mean)
    # nothing of the face's features: every zone vertex lies above the brows
    assert mean[z != NONE, 1].min() > lm[[19, 24], 1].min() - 60  # the nape is low
    front = z == 0
    assert mean[front, 1].min() > lm[[19, 24], 1].max() + 30  # the trichion, not the brows
    # left is the subject's left (+x: the side of landmark 45, the left eye's corner)
    assert lm[45, 0] > 0
    assert (mean[z == 3, 0] > 0).all() and (mean[z == 4, 0] < 0).all()
    # the crown lies behind the apex, the occiput behind and below it
    apex = mean[mean[:, 1].argmax()]
    assert mean[z == 2, 2].mean() < apex[2] < mean[z == 0, 2].mean()
    assert mean[z == 5, 1].mean() < mean[z == 2, 1].mean()
    # nearly all of the scalp the hair layer may leave S_final is zoned above the ears
    scalp = ~(r["face"] | r["ears"] | r["neck"])
    top = scalp & (mean[:, 1] > ZoneFrame.of(model).ears[1] + 30)
    assert (z[top] != NONE).mean() > 0.95


def test_zone_borders_are_smooth_curves_on_the_map(model):
    """A border follows the surface's points, not the model's faces: from one map
    column to the next the hairline moves by a pixel or two, where a staircase of
    faces jumps by the size of a face."""
    S = 512
    grid = scalpmap.map_grid(model, S, 90.0)
    on = grid["face"] >= 0
    z = np.full(on.shape, -2, np.int8)
    z[on] = zone_of(ZoneFrame.of(model), scalpmap.points(grid, model.mean, model.faces)[on])
    front = z == 0
    cols = [c for c in range(S) if front[:, c].sum() > 5]
    low = np.array([np.flatnonzero(front[:, c]).max() for c in cols])  # the front hairline
    assert len(cols) > 100
    assert np.abs(np.diff(low)).max() <= 3
    b = borders(z, on)
    assert b.any() and not (b & ~on).any()


def test_the_colour_rule_tells_hair_skin_and_undecided():
    rng = np.random.default_rng(0)
    skin = np.array([0.80, 0.60, 0.50])
    face = np.clip(skin * rng.normal(1.0, 0.03, (400, 3)), 0, 1)
    colours = np.array(
        [
            skin,  # skin
            [0.15, 0.10, 0.07],  # dark hair
            [0.62, 0.52, 0.20],  # fair (blond) hair: another hue
            [0.90, 0.88, 0.86],  # grey hair on fair skin: paler, greyer
            skin * 0.55,  # between the bands (2.4 spreads darker)
            skin,  # skin-coloured, where the hair layer is thick
            [np.nan, np.nan, np.nan],  # unseen
        ]
    )
    seen = np.isfinite(colours).all(axis=1)
    layer = np.array([False, False, False, False, False, True, False])
    cls, conf, rec = hairmap.classify(np.nan_to_num(colours), seen, face, 3.0, 1.5, layer)
    S, H, U = hairmap.SKIN, hairmap.HAIR, hairmap.UNDECIDED
    assert cls.tolist() == [S, H, H, U, U, U, hairmap.UNSEEN], (cls, rec)
    assert conf[0] == 1.0 and conf[1] == 1.0
    assert conf[3] == 0.0 and conf[5] == 0.0
    # no face to learn the skin from: nothing is decided
    cls2, _, rec2 = hairmap.classify(colours[:2], seen[:2], face[:5], 3.0, 1.5)
    assert (cls2 == U).all() and "too few" in rec2["reason"]


def _patch_map(hair_around: bool, disc_mm: float = 30.0, unseen_edge: bool = False):
    """A 0.5 mm-pixel map, its whole hair layer thick: a disc of the skin's hue,
    brighter (a lit scalp), inside dark hair crossed by strands of the skin's colour
    1 mm wide, or (hair_around False) inside skin-coloured hair all over."""
    rng = np.random.default_rng(1)
    skin = np.array([0.60, 0.42, 0.32])
    face = np.clip(skin * rng.normal(1.0, 0.03, (400, 3)), 0, 1)
    S = 240
    img = np.tile(np.array([0.12, 0.08, 0.06]) if hair_around else skin, (S, S, 1))
    img[:, 40:42] = skin  # a strand
    img[60:62, :] = skin
    yy, xx = np.mgrid[:S, :S]
    disc = np.hypot(yy - 150, xx - 150) * 0.5 < disc_mm / 2
    img[disc] = skin * 1.5  # lit more than the face: 1.6 spreads brighter
    seen = np.ones((S, S), bool)
    if unseen_edge:
        seen[:, 175:] = False  # the disc's right side meets the map's unseen part
    X, Y = np.meshgrid(np.arange(S) * 0.5, np.arange(S) * 0.5)
    pts = np.stack([X, Y, np.zeros((S, S))], -1)  # a flat map, mm
    layer = np.full((S, S), 12.0)  # S_outer bridges the patch
    return img, seen, pts, face, layer, disc


@pytest.mark.parametrize(
    "hair_around, disc_mm, unseen_edge, found",
    [
        (True, 30.0, False, True),
        (False, 30.0, False, False),
        (True, 8.0, False, False),
        (True, 30.0, True, False),
    ],
)
def test_a_bald_patch_inside_hair_is_skin_despite_the_thick_layer(
    hair_around, disc_mm, unseen_edge, found
):
    img, seen, pts, face, layer, disc = _patch_map(hair_around, disc_mm, unseen_edge)
    hm, rec = hairmap.hair_map(img, seen, pts, face, 3.0, 1.5, layer, 3.0, 6.0, 100.0)
    inside = disc & seen
    if found:
        # a 30 mm patch: 707 mm^2, less the pixels the opening rounds off
        assert (hm.classes[inside] == hairmap.SKIN).mean() > 0.97
        assert rec["bald_patches"]["count"] == 1
        assert rec["bald_patches"]["area_mm2"] == pytest.approx(np.pi * 15**2, rel=0.03)
        island = inside & (hm.classes == hairmap.SKIN)
        assert (hm.confidence[island] == hairmap.ISLAND_CONFIDENCE).all()
    else:
        # skin-coloured hair all round (a sculpted bust, fair hair on fair skin), a
        # patch smaller than patch_min_mm2, or one whose ring was not all seen
        assert (hm.classes[inside] == hairmap.UNDECIDED).all()
        assert rec["bald_patches"] == {"count": 0, "area_mm2": 0.0}
    # the strands of the skin's colour in the hair stay undecided
    assert (hm.classes[100:120, 40:42] == hairmap.UNDECIDED).all()
    if hair_around:
        assert (hm.classes[5:30, 100:120] == hairmap.HAIR).all()


def test_zone_coverage_is_area_weighted_over_the_decided_area():
    zones = np.array([[0, 0, 0, 0], [1, 1, -1, -2]], np.int8)
    cls = np.array([[2, 1, 3, 0], [2, 2, 2, 0]], np.int8)
    area = np.array([[1.0, 3.0, 2.0, 4.0], [1.0, 1.0, 5.0, 0.0]])
    cov = hairmap.zone_coverage(hairmap.HairMap(cls, np.ones_like(area), area), zones)
    f = cov["frontal"]
    assert f["area_mm2"] == 10.0
    assert f["seen_share"] == 0.6  # 6 of 10 mm^2 seen
    assert f["hair_pct"] == 25.0  # 1 of the 4 decided mm^2
    assert f["undecided_share"] == pytest.approx(2 / 6, abs=1e-4)
    assert cov["mid_scalp"]["hair_pct"] == 100.0
    assert f["decided_mm2"] == 4.0
    assert cov["vertex"] == {
        "area_mm2": 0.0,
        "decided_mm2": 0.0,
        "seen_share": None,
        "hair_pct": None,
        "undecided_share": None,
    }


def test_pixel_areas_add_up_to_the_surface():
    """A flat 100 x 100 mm patch sampled on a 51 x 51 grid: 2 mm pixels, 4 mm^2."""
    x = np.linspace(0, 100, 51)
    X, Y = np.meshgrid(x, x)
    pts = np.stack([X, Y, np.zeros_like(X)], -1)
    a = hairmap.pixel_areas(pts)
    np.testing.assert_allclose(a, 4.0)
    pts[0, 0] = np.nan
    assert hairmap.pixel_areas(pts)[0, 0] == 0.0


def test_hair_map_options_out_of_range_are_refused():
    with pytest.raises(ConfigError, match="skin_k < hair_k"):
        TextureConfig(hair_k=1.0, skin_k=2.0)
    with pytest.raises(ConfigError, match="hair_layer_mm"):
        TextureConfig(hair_layer_mm=0)
    with pytest.raises(ConfigError, match="skin_below_mm"):
        TextureConfig(skin_below_mm=-1)
    with pytest.raises(ConfigError, match="patch_min_mm2"):
        TextureConfig(patch_min_mm2=5)
    with pytest.raises(ConfigError, match="patch_brighter_k"):
        TextureConfig(patch_brighter_k=1.0)


def test_a_change_in_coverage_is_judged_against_the_visits_own_noise():
    def zone(pct, decided, seen=0.8):
        return {"hair_pct": pct, "decided_mm2": decided, "seen_share": seen}

    ref = {"vertex": zone(80.0, 5000.0), "frontal": zone(60.0, 400.0), "occipital": zone(0.0, 9e3)}
    cur = {
        "vertex": zone(60.0, 5000.0),
        "frontal": zone(52.0, 400.0, 0.3),
        "occipital": zone(1.0, 9e3),
    }
    ch = coverage_change(ref, cur)
    # 80% -> 60% over 50 patches each: SE 5.7 and 6.9 points, bound 17.9: found
    v = ch["vertex"]
    assert v["change_points"] == -20.0 and v["beyond_bound"]
    assert v["bound_points"] == pytest.approx(
        2 * np.hypot(100 * np.sqrt(0.16 / 50), 100 * np.sqrt(0.24 / 50)), abs=0.01
    )
    # 8 points over 4 patches is noise; and the two visits saw the zone differently
    f = ch["frontal"]
    assert f["change_points"] == -8.0 and not f["beyond_bound"] and not f["seen_alike"]
    # a zone without hair in either visit: the least bound
    assert ch["occipital"]["bound_points"] == pytest.approx(
        max(2.0, 2 * 100 * np.sqrt(0.01 * 0.99 / 90)), abs=0.01
    )
    # a zone neither visit decided: no change
    assert ch["mid_scalp"]["change_points"] is None and not ch["mid_scalp"]["beyond_bound"]


def test_the_zones_picture_is_drawn_and_bad_options_refused(tmp_path):
    import cv2
    from conftest import run_cli

    out = tmp_path / "zones.png"
    r = run_cli("model", "zones", "open", "--out", str(out), "--size", "128")
    assert r.returncode == 0, r.stderr
    img = cv2.imread(str(out))[..., ::-1] / 255.0
    assert img.shape == (128, 128, 3)
    # each zone's colour is in the picture
    from headfit.models.zones import COLOURS

    for c in COLOURS:
        assert (np.abs(img - c).max(axis=2) < 0.02).sum() > 20, c
    r = run_cli("model", "zones", "open", "--out", str(tmp_path / "z.jpg"))
    assert r.returncode != 0 and "must be a .png" in r.stderr
    r = run_cli("model", "zones", "open", "--out", str(tmp_path / "z.png"), "--size", "10")
    assert r.returncode != 0 and "--size must be in" in r.stderr
    r = run_cli("model", "zones", "nosuch.npz", "--out", str(tmp_path / "z.png"))
    assert r.returncode != 0 and "nosuch.npz" in r.stderr
    assert not (tmp_path / "z.png").exists() and not (tmp_path / "z.jpg").exists()
