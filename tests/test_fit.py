"""The fitting core: pose, linear shape fit, scalp features, sampling, degenerate input."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pycolmap
import pytest
import yaml

from headfit.core.cameras import Camera
from headfit.core.errors import HeadfitError
from headfit.core.geometry import Similarity, rotation_angle_deg
from headfit.core.render import look_at
from headfit.fit import scalp
from headfit.fit.config import FitConfig
from headfit.fit.observations import observations_of
from headfit.fit.records import sim_from_record
from headfit.fit.sampling import allpose, camera_angles, sample_frames, sample_mode, spread_frames
from headfit.fit.solve import Observations, keypoints, reprojection_px, solve_pose, solve_shape
from headfit.fit.stage1 import align_and_fit, stage1
from headfit.fit.stage2 import reuse
from headfit.fit.surface import SurfaceTerm
from headfit.models.model import load_model

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def model():
    return load_model("open")


def _views(n: int = 8, radius: float = 6.0, span_deg: float = 120.0) -> list[Camera]:
    """Pinhole cameras on an arc around the origin of SfM space, looking at it."""
    cam = pycolmap.Camera.create_from_model_name(1, "PINHOLE", 1000.0, 960, 540)
    views = []
    for i, az in enumerate(np.radians(np.linspace(-span_deg / 2, span_deg / 2, n))):
        eye = radius * np.array([np.sin(az), 0.15 * np.cos(3 * az), np.cos(az)])
        R, t = look_at(eye, np.zeros(3))
        views.append(Camera(f"{i:04d}.jpg", cam, R, t))
    return views


def _true_T() -> Similarity:
    """Model (mm) to SfM space: 1 unit = 100 mm, a small rotation and offset."""
    R = cv2.Rodrigues(np.array([0.1, -0.2, 0.05]))[0]
    return Similarity(0.01, R, np.array([0.1, -0.05, 0.2]))


def _observe(model, views, T, vertices, vids, rng=None, noise_px=0.0) -> Observations:
    parts = []
    for i, v in enumerate(views):
        X = vertices[vids]
        P = v.to_camera(T.apply(X))
        xy = P[:, :2] / P[:, 2:3]
        if rng is not None:
            xy = xy + rng.normal(scale=noise_px / v.focal, size=xy.shape)
        vv = np.repeat(vids[:, None], 3, axis=1)
        bary = np.tile([1.0, 0.0, 0.0], (len(vids), 1))
        parts.append(observations_of(v, i, vv, bary, xy, 1.0, 0))
    return Observations.concat(parts)


def _landmark_views(model, seed: int, noise_px: float) -> tuple[Similarity, Observations]:
    """The mean head's inner landmarks seen by `_views()` under `_true_T()`, with noise."""
    T = _true_T()
    vids = model.faces[model.landmark_faces[17:], 0]
    rng = np.random.default_rng(seed)
    return T, _observe(model, _views(), T, model.mean, vids, rng, noise_px=noise_px)


def test_pose_solver_recovers_a_known_pose_from_noisy_projections(model):
    T, obs = _landmark_views(model, seed=1, noise_px=1.0)
    # Start 6 degrees and 2 cm off.
    dR = cv2.Rodrigues(np.array([0.06, 0.07, -0.05]))[0]
    T0 = Similarity(T.s, dR @ T.R, T.t + [0.02, -0.01, 0.015])
    X = keypoints(model.mean, obs)
    assert np.sqrt(np.mean(reprojection_px(T0, X, obs) ** 2)) > 10
    got, inlier = solve_pose(T0, X, obs)
    assert rotation_angle_deg(got.R @ T.R.T) < 0.2
    assert np.linalg.norm(got.t - T.t) < 3e-3  # 0.3 mm (1 unit = 100 mm)
    assert np.sqrt(np.mean(reprojection_px(got, X, obs)[inlier] ** 2)) < 1.5


def test_pose_solver_drops_gross_outliers(model):
    T, obs = _landmark_views(model, seed=2, noise_px=0.5)
    rng = np.random.default_rng(2)
    bad = rng.choice(len(obs), 20, replace=False)
    obs.xy[bad] += 0.05  # 50 px off
    got, inlier = solve_pose(T, keypoints(model.mean, obs), obs)
    assert not inlier[bad].any() and inlier.sum() >= len(obs) - 25
    assert rotation_angle_deg(got.R @ T.R.T) < 0.1


def test_linear_fit_recovers_a_known_alpha_as_lambda_goes_to_zero(model):
    views = _views(n=6)
    T = _true_T()
    alpha_true = model.sample_alpha(seed=3, sd=1.0)
    truth = model.shape(alpha_true)
    vids = np.arange(0, model.n_vertices, 3)
    obs = _observe(model, views, T, truth, vids)
    alpha = np.zeros(model.n_components)
    for _ in range(30):  # depths come from the current shape: iterate to the fixed point
        alpha, rms = solve_shape(model, T, alpha, obs, lam=1e-8, k=model.n_components)
    err = np.abs(alpha - alpha_true) / np.sqrt(model.eigenvalues)
    assert err.max() < 0.01  # within 1% of a standard deviation, every component
    assert rms < 0.05
    # The prior pulls towards the mean: a huge lambda gives nearly alpha = 0.
    strong, _ = solve_shape(
        model, T, np.zeros(model.n_components), obs, lam=1e9, k=model.n_components
    )
    assert np.abs(strong / np.sqrt(model.eigenvalues)).max() < 0.01


def test_an_anchor_holds_its_vertices_against_the_data(model):
    # Observations of a head away from the mean; an anchor holding its face where
    # the mean shape has it.
    views, T = _views(n=6), _true_T()
    truth = model.shape(model.sample_alpha(seed=3, sd=1.0))
    obs = _observe(model, views, T, truth, np.arange(0, model.n_vertices, 3))
    k = model.n_components
    face = np.nonzero(model.regions["face"])[0]

    def fit_with(anchor):
        alpha = np.zeros(k)
        for _ in range(10):
            alpha, _ = solve_shape(model, T, alpha, obs, 1e-6, k, anchor=anchor)
        return alpha

    def face_off(alpha):  # mm from the mean's face
        return float(np.abs(model.shape(alpha)[face] - model.mean[face]).max())

    free = fit_with(None)
    assert face_off(free) > 1.0  # the data move the face
    assert face_off(fit_with((face, model.mean[face], 1e9))) < 0.05
    np.testing.assert_allclose(fit_with((face, model.mean[face], 0.0)), free)


def _cranium_error(model, alpha, truth, ids) -> float:
    """Mean distance (mm) of the vertices `ids` from the truth's."""
    return float(np.linalg.norm(model.shape(alpha)[ids] - truth[ids], axis=1).mean())


def test_the_surface_term_pulls_the_cranium_onto_g(model):
    # The face's landmarks seen from an arc say little of the back of the head; G, the
    # true head's surface, says where it is.
    views, T = _views(n=6), _true_T()
    truth = model.shape(model.sample_alpha(seed=5, sd=1.5))
    obs = _observe(model, views, T, truth, model.faces[model.landmark_faces[17:], 0])
    g_sfm = T.apply(truth)
    term = SurfaceTerm(model, g_sfm, weight=3000.0)
    k = model.n_components

    def fit_with(surface):
        alpha = np.zeros(k)
        for _ in range(10):
            extra = surface.anchors(alpha, T) if surface else None
            alpha, _ = solve_shape(model, T, alpha, obs, 100.0, k, extra=extra)
        return alpha

    cranium = term.vertex_ids
    assert len(cranium) > 200
    without, with_g = fit_with(None), fit_with(term)
    assert _cranium_error(model, without, truth, cranium) > 3.0
    assert _cranium_error(model, with_g, truth, cranium) < 0.5 * _cranium_error(
        model, without, truth, cranium
    )
    # weight 0 is the paper's stage 2: no term at all
    assert SurfaceTerm(model, g_sfm, weight=0.0).anchors(np.zeros(k), T) == []


def test_the_surface_term_leaves_out_what_is_not_the_cranium(model):
    T = _true_T()
    head = model.mean
    chin_y = model.landmarks(head)[8][1]
    # G: the head, a rod below the chin and a fragment 60 mm behind the head
    rod = np.stack(
        [np.zeros(200), np.linspace(chin_y - 150, chin_y - 5, 200), np.zeros(200)], axis=1
    )
    far = head[head[:, 2] < head[:, 2].min() + 20] - [0.0, 0.0, 60.0]
    g = np.concatenate([head, rod, far])
    term = SurfaceTerm(model, T.apply(g), weight=100.0, ear_margin_mm=15.0)
    pairs = term.anchors(np.zeros(model.n_components), T)
    assert len(pairs) == 2 and all(w == 50.0 for _, _, w in pairs)
    ids = np.concatenate([p[0] for p in pairs])
    targets = np.concatenate([p[1] for p in pairs])
    r = model.regions
    assert not (r["face"] | r["ears"] | r["neck"])[ids].any()
    ear = head[r["ears"]]
    assert np.linalg.norm(head[ids][:, None] - ear[None], axis=2).min() >= 15.0
    reach = 0.14 * np.ptp(head[:, 0])
    assert np.linalg.norm(head[ids] - targets, axis=1).max() < reach
    # neither the rod nor the fragment is a target: every target is a point of the head
    d = np.linalg.norm(targets[:, None] - head[None], axis=2).min(axis=1)
    assert d.max() < 1e-6
    # the head region moves the face too, still not the neck
    ids_head = np.concatenate(
        [
            p[0]
            for p in SurfaceTerm(model, T.apply(g), 100.0, region="head").anchors(
                np.zeros(model.n_components), T
            )
        ]
    )
    assert r["face"][ids_head].any() and not r["neck"][ids_head].any()


def _disc_and_arc(inset: float = 10.0):
    """A disc silhouette of radius 100 px and the model's scalp: an arc of 181 points
    above its centre, `inset` px inside the disc's edge. cv2's disc about pixel
    (300, 220) is centred at (300.5, 220.5) in pixel-centre coordinates (the top-left
    pixel's centre is (0.5, 0.5))."""
    c, r = np.array([300.5, 220.5]), 100.0
    mask = np.zeros((400, 600), np.uint8)
    cv2.circle(mask, (300, 220), 100, 255, -1)
    ang = np.radians(np.linspace(0, 180, 181))
    return mask, c, r, c + (r - inset) * np.stack([np.cos(ang), -np.sin(ang)], axis=1)


def test_scalp_features_on_a_known_silhouette():
    mask, c, r, model_px = _disc_and_arc()
    sf = scalp.features(model_px, np.arange(181), np.array([0.0, -1.0]), mask, n_points=3)
    assert len(sf.vertex) == 3
    # left, top, right of the upper half of the disk: each at the radius along its
    # direction (within a pixel), and the model's own extreme vertices
    np.testing.assert_allclose(sf.direction, [[-1, 0], [0, -1], [1, 0]], atol=1e-12)
    np.testing.assert_allclose(((sf.image_px - c) * sf.direction).sum(1), r, atol=1.0)
    np.testing.assert_allclose(sf.image_px[1], c + [0, -r], atol=1.0)
    np.testing.assert_array_equal(sf.vertex, [180, 90, 0])
    # A tilted head: up along a diagonal picks the diagonal extremes.
    up = np.array([1.0, -1.0]) / np.sqrt(2)
    sf = scalp.features(model_px, np.arange(181), up, mask, n_points=5)
    assert len(sf.vertex) == 5
    np.testing.assert_allclose(sf.image_px[2], c + r * up, atol=1.0)
    # A silhouette that reaches the frame's border there is the frame, not the head.
    cut = mask.copy()
    cut[150:215, :] = 255
    sf = scalp.features(model_px, np.arange(181), np.array([0.0, -1.0]), cut, 3)
    assert len(sf.vertex) == 1 and sf.vertex[0] == 90
    # A feature far from the model's (a hole in G) is left out.
    sf = scalp.features(model_px - [0, 40], np.arange(181), np.array([0.0, -1.0]), mask, 3, 25.0)
    assert 90 not in sf.vertex
    # The top of the outline marked as a hole's rim (value 128): no top feature there,
    # unless rims are used as the paper does.
    rim = mask.copy()
    rim[100:140][rim[100:140] > 0] = scalp.RIM
    sf = scalp.features(model_px, np.arange(181), np.array([0.0, -1.0]), rim, n_points=3)
    np.testing.assert_array_equal(sf.vertex, [180, 0])
    sf = scalp.features(model_px, np.arange(181), np.array([0.0, -1.0]), rim, 3, skip_rims=False)
    np.testing.assert_array_equal(sf.vertex, [180, 90, 0])


def test_scalp_features_along_the_model_outline_normals():
    mask, c, r, model_px = _disc_and_arc()
    h, w = mask.shape
    up = np.array([0.0, -1.0])
    sf = scalp.normal_features(model_px, np.arange(181), up, mask, 3, 50.0)
    # the outline along each direction from the model's extreme point, to a fraction
    # of a pixel (the rasterised disc's edge is within half a pixel of the radius)
    np.testing.assert_array_equal(sf.vertex, [180, 90, 0])
    np.testing.assert_allclose(np.linalg.norm(sf.image_px - c, axis=1), r, atol=0.6)
    np.testing.assert_allclose(sf.image_px - sf.model_px, 10 * sf.direction, atol=0.6)
    # A model larger than the silhouette is matched inwards, along the same normals.
    big = _disc_and_arc(inset=-8.0)[3]
    sf = scalp.normal_features(big, np.arange(181), up, mask, 3, 50.0)
    np.testing.assert_allclose(((sf.image_px - sf.model_px) * sf.direction).sum(1), -8, atol=0.6)
    # A flat top with a narrow bump off to the side: the silhouette's own extreme
    # slides to the bump; the normal match stays over the model's top point.
    flat = np.zeros((h, w), np.uint8)
    flat[100:300, 150:450] = 255
    flat[80:100, 400:410] = 255  # the bump, 20 px high
    xs = np.linspace(160, 440, 281)
    arc = np.stack([xs, 110 + (xs - 300) ** 2 / 4000], axis=1)
    normal = scalp.normal_features(arc, np.arange(281), up, flat, 3, 50.0)
    extreme = scalp.features(arc, np.arange(281), up, flat, 3, 150.0)
    top_n = normal.image_px[normal.vertex == 140][0]
    top_e = extreme.image_px[extreme.vertex == 140][0]
    np.testing.assert_allclose(top_n, [300.0, 100.0], atol=0.5)
    assert top_e[1] < 81 and 400 <= top_e[0] <= 410
    # A hole inside the outline (seen through G) is not the outline.
    holed = mask.copy()
    cv2.circle(holed, (300, 125), 4, 0, -1)  # 5 px above the model's top point
    sf = scalp.normal_features(model_px, np.arange(181), up, holed, 3, 50.0)
    np.testing.assert_allclose(sf.image_px[1], c + [0, -r], atol=0.6)
    # The top of the outline marked as a hole's rim: skipped, or used as the paper.
    rim = mask.copy()
    rim[100:140][rim[100:140] > 0] = scalp.RIM
    sf = scalp.normal_features(model_px, np.arange(181), up, rim, 3, 50.0)
    np.testing.assert_array_equal(sf.vertex, [180, 0])
    sf = scalp.normal_features(model_px, np.arange(181), up, rim, 3, 50.0, skip_rims=False)
    np.testing.assert_array_equal(sf.vertex, [180, 90, 0])
    # No crossing within reach (a hole in G there): no feature.
    sf = scalp.normal_features(model_px - [0, 40], np.arange(181), up, mask, 3, 25.0)
    assert 90 not in sf.vertex
    # An outline cut by the frame's border is the frame, not the head.
    cut = mask.copy()
    cut[200:240, :] = 255  # a band through the model's left and right points
    sf = scalp.normal_features(model_px, np.arange(181), up, cut, 3, 400.0)
    assert list(sf.vertex) == [90]


def test_sampling_picks_one_frame_per_step_within_the_elevation_limit():
    angles = {f"{i:04d}.jpg": (az, 10.0) for i, az in enumerate(np.arange(-180, 180, 5.0))}
    angles["high.jpg"] = (0.0, 60.0)
    s = sample_frames(angles, 15.0, 30.0)
    assert len(s) == 24
    assert all(abs(x["azimuth_deg"] - x["target_deg"] + 180) % 360 - 180 <= 7.5 for x in s)
    assert "high.jpg" not in {x["file"] for x in s}
    assert sample_frames({"a.jpg": (0.0, 45.0)}, 15.0, 30.0) == []


def test_a_photo_set_fits_every_photo_and_a_video_one_frame_per_step():
    assert sample_mode(FitConfig(), "images") == "all"
    assert sample_mode(FitConfig(), "video") == "bins"
    assert sample_mode(FitConfig(), None) == "bins"
    assert sample_mode(FitConfig(allpose_sample="all"), "video") == "all"
    assert sample_mode(FitConfig(allpose_sample="bins"), "images") == "bins"
    with pytest.raises(HeadfitError, match="allpose_sample"):
        FitConfig(allpose_sample="every")


def test_spread_frames_keeps_every_view_or_spreads_the_ones_it_keeps():
    # a photo set: 90 photos at head height every 4 degrees, 8 from above
    angles = {f"{i:04d}.jpg": (az, 5.0) for i, az in enumerate(np.arange(-180, 180, 4.0))}
    angles.update({f"top{i}.jpg": (az, 70.0) for i, az in enumerate(range(0, 360, 45))})
    everything = spread_frames(angles, 200)
    assert [s["file"] for s in everything] == sorted(angles)  # no elevation limit
    s = spread_frames(angles, 12)
    assert len(s) == 12 and "0045.jpg" in {x["file"] for x in s}  # azimuth 0: the face
    ring = np.sort([x["azimuth_deg"] for x in s if x["elevation_deg"] < 30])
    gaps = np.diff(np.concatenate([ring, ring[:1] + 360]))
    assert len(ring) >= 8 and gaps.max() <= 60  # around the head, no side left out
    assert any(x["elevation_deg"] > 30 for x in s)  # and the top, seen from above
    assert spread_frames(angles, 12) == s  # deterministic


def test_allpose_takes_its_sample_from_the_source_type(tmp_path, model):
    _tiny_inputs(tmp_path, model, n_fit=3)
    _stage1(tmp_path)
    meta = tmp_path / "frames.json"
    args = (tmp_path / "fit/stage1.json", tmp_path / "sfm", tmp_path / "allpose.json")
    meta.write_text(json.dumps({"source_type": "images"}))
    rec = allpose(*args, FitConfig(max_sampled_frames=3), frames_meta=meta)
    assert rec["sample"] == "all" and len(rec["sampled"]) == 3
    assert json.loads((tmp_path / "allpose.json").read_text())["sampled"] == rec["sampled"]
    assert len(allpose(*args, FitConfig(), frames_meta=meta)["sampled"]) == 6
    meta.write_text(json.dumps({"source_type": "video"}))
    rec = allpose(*args, FitConfig(azimuth_step_deg=90.0), frames_meta=meta)
    assert rec["sample"] == "bins" and 1 <= len(rec["sampled"]) <= 3  # 6 views over 120 deg


def test_camera_angles_in_the_head_frame(model):
    T = _true_T()
    views = {v.name: v for v in _views(n=5, span_deg=180)}
    ang = camera_angles(T, views)
    # The cameras sit at -90..90 degrees about SfM's y axis; in the head's frame the
    # azimuths are shifted by T's rotation, but their spacing stays 45 degrees.
    az = np.array([ang[n][0] for n in sorted(ang)])
    np.testing.assert_allclose(np.diff(np.unwrap(np.radians(az))), np.radians(45), atol=0.05)


def _tiny_inputs(
    tmp_path: Path,
    model,
    n_fit: int,
    n_faces: int | None = None,
    extra: dict[int, list[np.ndarray]] | None = None,
    subject_in: set[int] | None = None,
    noise_px: float = 0.0,
):
    """A G (the true head in SfM space), an SfM model of 6 views and landmarks.json:
    the subject's true landmarks in the first `n_faces` frames (those in
    `subject_in`, if given), `extra` faces (68, 2) per frame as further candidates,
    listed first (so the landmarks stage would have taken them)."""
    from headfit.core.meshio import write_ply

    views = _views(n=6)
    T = _true_T()
    rec = pycolmap.Reconstruction()
    cam = views[0].intrinsics
    rec.add_camera_with_trivial_rig(cam)
    frames = []
    lm = model.landmarks()
    rng = np.random.default_rng(0)
    n_faces = len(views) if n_faces is None else n_faces
    subject_in = set(range(n_faces)) if subject_in is None else subject_in
    for i, v in enumerate(views):
        im = pycolmap.Image(name=v.name, camera_id=cam.camera_id, image_id=i + 1)
        rec.add_image_with_trivial_frame(im, pycolmap.Rigid3d(pycolmap.Rotation3d(v.R), v.t))
        px = v.project(T.apply(lm))[0] + rng.normal(scale=noise_px, size=(68, 2))
        cands = [
            {"points": p.tolist(), "box": [0, 0, 1, 1], "yaw_deg": 0.0}
            for p in (extra or {}).get(i, [])
        ]
        if i in subject_in:
            cands.append({"points": px.tolist(), "box": [0, 0, 2, 2], "yaw_deg": 0.0})
        frames.append(
            {
                "file": v.name,
                "index": i,
                "face": cands[0] if cands else None,
                "frontal": bool(cands),
                "candidates": cands,
            }
        )
    (tmp_path / "sfm" / "model").mkdir(parents=True)
    rec.write(str(tmp_path / "sfm" / "model"))
    write_ply(tmp_path / "G.ply", T.apply(model.mean), model.faces)
    names = [f["file"] for f in frames if f["face"]]
    (tmp_path / "landmarks.json").write_text(
        json.dumps(
            {"frames": frames, "frontal": names, "fit": names[:n_fit], "withheld": names[n_fit:]}
        )
    )
    return T


def _stage1(tmp_path: Path, cfg: FitConfig | None = None) -> dict:
    """Stage 1 on `_tiny_inputs`' files (two iterations unless told)."""
    return stage1(
        tmp_path / "G.ply",
        tmp_path / "sfm",
        tmp_path / "landmarks.json",
        tmp_path / "fit",
        cfg or FitConfig(iterations=2),
    )


def _other_face(model, views, scale: float = 1.3, shift=(0.9, 0.2, -1.5)) -> list[np.ndarray]:
    """A larger face behind the subject, seen by each of `views` (a bust, a poster)."""
    T = _true_T()
    other = Similarity(T.s * scale, T.R, T.t + np.array(shift))
    return [v.project(other.apply(model.landmarks()))[0] for v in views]


def test_stage1_recovers_the_pose_of_a_known_head(tmp_path, model):
    T = _tiny_inputs(tmp_path, model, n_fit=3)
    cfg = FitConfig(iterations=3, lam=1e4)
    rec = stage1(
        tmp_path / "G.ply", tmp_path / "sfm", tmp_path / "landmarks.json", tmp_path / "fit", cfg
    )
    got = sim_from_record(rec["T"])
    assert rotation_angle_deg(got.R @ T.R.T) < 0.5
    assert got.s == pytest.approx(T.s, rel=0.02)
    assert rec["residuals"][-1]["landmarks_rms_px"] < 1.0
    assert rec["landmarks_rms_iod"] < 0.01 and rec["dropped_frames"] == []
    assert np.isfinite(rec["alpha_front"]).all()
    for name in ("S_front.ply", "S_front_sfm.ply", "S_mean_sfm.ply", "stage1.json", "faces.json"):
        assert (tmp_path / "fit" / name).is_file()


def test_a_single_frontal_frame_is_a_clear_error(tmp_path, model):
    _tiny_inputs(tmp_path, model, n_fit=1, n_faces=1)
    with pytest.raises(HeadfitError, match="1 registered frames hold a near-frontal face"):
        stage1(tmp_path / "G.ply", tmp_path / "sfm", tmp_path / "landmarks.json", tmp_path / "fit")
    assert not (tmp_path / "fit" / "stage1.json").exists()


def test_the_subject_is_chosen_over_another_face_in_every_frame(tmp_path, model):
    """Another, larger face in frames 0, 2 and 4, listed first (a photo set's
    chooser takes the largest); in frame 4 the subject was not detected at all."""
    views = _views(n=6)
    other = _other_face(model, views)
    extra = {i: [other[i]] for i in (0, 2, 4)}
    _tiny_inputs(tmp_path, model, n_fit=3, extra=extra, subject_in={0, 1, 2, 3, 5})
    rec = _stage1(tmp_path)
    faces = json.loads((tmp_path / "fit" / "faces.json").read_text())
    by = {r["file"]: r for r in faces["frames"]}
    assert faces["frontal"] == ["0000.jpg", "0001.jpg", "0002.jpg", "0003.jpg", "0005.jpg"]
    for name in faces["frontal"]:  # the subject's candidate (box [0, 0, 2, 2]) every time
        assert by[name]["face"]["box"] == [0, 0, 2, 2]
    assert by["0004.jpg"]["face"] is None and not by["0004.jpg"]["frontal"]
    assert sorted(faces["consensus"]["changed"]) == ["0000.jpg", "0002.jpg"]
    rejected = {r["file"]: r for r in faces["consensus"]["rejected"]}
    assert set(rejected) == {"0004.jpg"} and rejected["0004.jpg"]["residual_iod"] > 1.0
    assert rejected["0004.jpg"]["reason"] == "another face"
    assert faces["consensus"]["frames_on_other_faces"] == 1  # frame 4: the other face only
    assert rec["rejected_frames"] == faces["consensus"]["rejected"]
    assert rec["landmarks_rms_iod"] < 0.01
    assert set(faces["fit"]) | set(faces["withheld"]) == set(faces["frontal"])


def test_another_face_seen_more_often_than_the_subject_stops_the_fit(tmp_path, model):
    views = _views(n=6)
    other = _other_face(model, views)
    extra = {i: [other[i]] for i in range(6)}
    _tiny_inputs(tmp_path, model, n_fit=3, extra=extra, subject_in={0, 5})
    with pytest.raises(HeadfitError, match=r"do not agree on one head: .* [1-9] on another face"):
        stage1(tmp_path / "G.ply", tmp_path / "sfm", tmp_path / "landmarks.json", tmp_path / "fit")
    assert not (tmp_path / "fit" / "stage1.json").exists()


def _off_in_one_fit_frame(tmp_path: Path, model, share: float) -> None:
    """`_tiny_inputs` with three fit frames, the third one's points (but the jawline)
    shifted sideways by `share` of its inter-ocular distance."""
    _tiny_inputs(tmp_path, model, n_fit=3)
    lm = json.loads((tmp_path / "landmarks.json").read_text())
    f = lm["frames"][2]
    pts = np.array(f["candidates"][0]["points"])
    iod = np.linalg.norm(pts[36] - pts[45])
    pts[17:] += [share * iod, 0.0]
    f["candidates"][0]["points"] = f["face"]["points"] = pts.tolist()
    (tmp_path / "landmarks.json").write_text(json.dumps(lm))


def test_stage1_drops_a_fit_frame_whose_points_stay_off(tmp_path, model):
    """The subject's points shifted by 14% of the inter-ocular distance in one fit
    frame: within the subject check's tolerance, but not the fit's."""
    _off_in_one_fit_frame(tmp_path, model, 0.14)
    rec = _stage1(tmp_path)
    assert [d["file"] for d in rec["dropped_frames"]] == ["0002.jpg"]
    assert rec["dropped_frames"][0]["rms_iod"] > 0.12
    assert "0002.jpg" not in rec["frames"] and rec["landmarks_rms_iod"] < 0.02


def test_stage1_drops_a_frame_beyond_its_tightest_majority_bound(tmp_path, model):
    """Points 7% of the inter-ocular distance off in one of three fit frames: within
    the loosest bound (12%), beyond the tightest (6%), at which the other two are
    still a majority, so it is dropped; with no tighter bound it is kept."""
    _off_in_one_fit_frame(tmp_path, model, 0.07)
    rec = _stage1(tmp_path)
    assert rec["frame_rms_iod_bound"] == 0.06
    assert [d["file"] for d in rec["dropped_frames"]] == ["0002.jpg"]
    assert 0.06 < rec["dropped_frames"][0]["rms_iod"] < 0.12
    loose = FitConfig(iterations=2, frame_rms_iod_steps=())
    rec = stage1(
        tmp_path / "G.ply", tmp_path / "sfm", tmp_path / "landmarks.json", tmp_path / "fit", loose
    )
    assert rec["frame_rms_iod_bound"] == 0.12 and rec["dropped_frames"] == []
    assert "0002.jpg" in rec["frames"] and rec["landmarks_rms_iod"] > 0.02


def test_stage1_stops_when_its_landmarks_stay_far_from_the_head(tmp_path, model):
    """Landmarks 14% of the inter-ocular distance off in every frame (a wrong head):
    stage 1 stops with one line, and leaves no result."""
    _tiny_inputs(tmp_path, model, n_fit=3, noise_px=9.0)
    cfg = FitConfig(iterations=2, subject_tau=0.5, max_frame_rms_iod=0.5)
    with pytest.raises(HeadfitError, match=r"stage 1's landmark RMS .* above fit.max_landmark"):
        stage1(
            tmp_path / "G.ply", tmp_path / "sfm", tmp_path / "landmarks.json", tmp_path / "fit", cfg
        )
    assert not (tmp_path / "fit" / "stage1.json").exists()


def test_a_drifting_alternation_keeps_its_best_iterate(model):
    # Landmarks of the mean head on G and in the frames; from the 4th call on the
    # builder's observations drift (each call moves them 3 px further), as a fit
    # that G's outlines cannot hold wanders off after converging.
    views, T_true = _views(n=6), _true_T()
    vids = model.faces[model.landmark_faces[17:], 0]
    g = np.full((68, 3), np.nan)
    g[17:] = T_true.apply(model.landmarks(model.mean)[17:])
    calls = []

    def build(alpha, T):
        calls.append(1)
        obs = _observe(model, views, T_true, model.mean, vids)
        shift = 3.0 * max(0, len(calls) - 3) / views[0].focal
        obs.xy = obs.xy + shift
        return obs

    cfg = FitConfig(iterations=8)
    last = align_and_fit(model, cfg, g, build, np.zeros(model.n_components))
    calls.clear()
    best = align_and_fit(model, cfg, g, build, np.zeros(model.n_components), keep_best=True)
    rms = [r["reprojection_rms_px"] for r in best["history"]]
    assert last["chosen_iteration"] == len(last["history"]) - 1
    assert best["chosen_iteration"] == int(np.argmin(rms)) < 4
    assert min(rms) < 0.5 < rms[-1]
    # the returned head is the chosen iterate's: it reprojects onto the first frames
    X = keypoints(model.shape(best["alpha"]), _observe(model, views, T_true, model.mean, vids))
    undrifted = _observe(model, views, T_true, model.mean, vids)
    assert np.sqrt(np.mean(reprojection_px(best["T"], X, undrifted) ** 2)) < 0.5


def test_collinear_landmarks_are_a_clear_error(model):
    g = np.full((68, 3), np.nan)
    g[17:] = np.outer(np.linspace(0, 1, 51), [1.0, 2.0, 3.0])

    def build(alpha, T):
        raise AssertionError("T_sim must fail before any observation is built")

    with pytest.raises(HeadfitError, match="collinear"):
        align_and_fit(model, FitConfig(), g, build, np.zeros(model.n_components))
    few = np.full((68, 3), np.nan)
    few[30:33] = np.eye(3)
    with pytest.raises(HeadfitError, match="only 3 landmarks on G"):
        align_and_fit(model, FitConfig(), few, build, np.zeros(model.n_components))


def test_fit_config_rejects_bad_values():
    with pytest.raises(HeadfitError, match="jawline"):
        FitConfig(jawline="maybe")
    with pytest.raises(HeadfitError, match="odd"):
        FitConfig(scalp_points=4)
    with pytest.raises(HeadfitError, match="frame_rms_iod_steps"):
        FitConfig(frame_rms_iod_steps=(0.06, 0.2))  # looser than max_frame_rms_iod
    with pytest.raises(HeadfitError, match="surface_region"):
        FitConfig(surface_region="face")
    with pytest.raises(HeadfitError, match="stage2_surface_weight"):
        FitConfig(stage2_surface_weight=-1.0)


def test_schema_defaults_equal_the_fit_defaults():
    import dataclasses

    schema = yaml.safe_load((ROOT / "workflow/schemas/config.schema.yaml").read_text())
    props = schema["properties"]["fit"]["properties"]
    want = {f.name: f.default for f in dataclasses.fields(FitConfig)}
    want = {k: list(v) if isinstance(v, tuple) else v for k, v in want.items()}  # YAML lists
    assert {k: v["default"] for k, v in props.items()} == want


def test_a_reference_head_is_mapped_onto_a_new_video(tmp_path, model):
    T = _tiny_inputs(tmp_path, model, n_fit=3)
    ref = tmp_path / "ref"
    ref.mkdir()
    alpha = model.sample_alpha(seed=5, sd=0.5)
    (ref / "stage2.json").write_text(
        json.dumps({"alpha_final": alpha.tolist(), "model": model.name})
    )
    rec = reuse(
        ref, tmp_path / "G.ply", tmp_path / "sfm", tmp_path / "landmarks.json", tmp_path / "fit"
    )
    assert rec["alpha_final"] == alpha.tolist()  # the shape is the reference's
    got = sim_from_record(rec["T"])
    assert rotation_angle_deg(got.R @ T.R.T) < 1.0
    poses = json.loads((tmp_path / "fit" / "poses.json").read_text())["frames"]
    assert len(poses) == 6
    assert (tmp_path / "fit" / "faces.json").is_file()
    m2c = np.array(poses["0000.jpg"]["model_to_camera"])
    assert m2c.shape == (4, 4) and np.isfinite(m2c).all()
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "stage2.json").write_text(json.dumps({"alpha_final": [0.0, 1.0], "model": model.name}))
    with pytest.raises(HeadfitError, match="alpha has 2 entries"):
        reuse(
            bad, tmp_path / "G.ply", tmp_path / "sfm", tmp_path / "landmarks.json", tmp_path / "f2"
        )


def test_the_cli_reads_the_consensus_bounds_as_the_workflow_writes_them():
    """`cli_options` writes a YAML list as comma-separated numbers and [] as ''."""
    from headfit.cli import build_parser

    def steps(*flag: str):
        args = build_parser(only="stage1").parse_args(
            ["stage1", "--mesh", "G.ply", "--sfm", "s", "--landmarks", "l", "--out-dir", "o"]
            + list(flag)
        )
        return args.frame_rms_iod_steps

    assert steps() == (0.06, 0.08)
    assert steps("--frame-rms-iod-steps", "0.05,0.1") == (0.05, 0.1)
    assert steps("--frame-rms-iod-steps", "") == ()
