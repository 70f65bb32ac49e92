"""The open morphable model: acceptance figures, validity of its span, landmarks."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import run_cli

from headfit.models.measures import head_measures
from headfit.models.model import MorphableModel, load_model, packaged_model_path
from headfit.models.open_surface import self_intersecting_faces


@pytest.fixture(scope="module")
def model() -> MorphableModel:
    return load_model("open")


def test_info_reports_the_acceptance_figures():
    proc = run_cli("model", "info", "open", "--json")
    assert proc.returncode == 0, proc.stderr
    info = json.loads(proc.stdout)
    assert 3000 <= info["n_vertices"] <= 30000
    assert info["n_components"] >= 30
    assert info["variance_kept"] == pytest.approx(0.995, abs=0.001)
    assert info["n_landmarks"] == 68
    assert set(info["regions"]) == {"face", "scalp_top", "ears", "neck"}
    assert all(n > 0 for n in info["regions"].values())
    assert 135 <= info["mean_breadth_mm"] <= 170
    assert 170 <= info["mean_length_mm"] <= 210
    assert 200 <= info["mean_height_mm"] <= 250


def test_model_is_well_formed(model: MorphableModel):
    U = model.U
    assert np.allclose(U.T @ U, np.eye(model.n_components), atol=1e-4)
    assert np.all(np.diff(model.eigenvalues) <= 0)  # sorted variances
    # frame: y up (vertex above menton), +z out of the face (nose in front of the
    # back of the head), origin near the head centre
    lm = model.landmarks()
    assert lm[8, 1] < lm[27, 1] < model.mean[:, 1].max()
    assert lm[30, 2] > model.mean[:, 2].min() + 150
    head = model.mean[~model.regions["neck"]]
    assert np.abs((head.min(axis=0) + head.max(axis=0)) / 2).max() < 1.0  # bbox centre
    # image-left eye corner (36) is on the subject's right: -x
    assert lm[36, 0] < 0 < lm[45, 0]
    # regions do not overlap where they must not
    assert not np.any(model.regions["face"] & model.regions["scalp_top"])
    assert not np.any(model.regions["ears"] & model.regions["face"])
    # surface is one sheet: manifold edges, outward normals (positive volume once
    # the neck is capped is hard to test; use the top of the head's normal instead)
    import trimesh

    mesh = trimesh.Trimesh(model.mean, model.faces, process=False)
    assert mesh.is_winding_consistent
    top = np.argmax(mesh.triangles_center[:, 1])
    assert mesh.face_normals[top, 1] > 0.5
    from scipy.sparse.csgraph import connected_components

    n_parts, _ = connected_components(mesh.edges_sparse, directed=False)
    assert n_parts == 1


def test_mean_has_no_self_intersections(model: MorphableModel):
    assert self_intersecting_faces(model.mean, model.faces).sum() == 0


@pytest.mark.parametrize("k", range(10))
def test_plus_minus_3_sd_are_valid_heads(model: MorphableModel, k: int):
    for s in (-3.0, 3.0):
        sd = np.zeros(k + 1)
        sd[k] = s
        v = model.shape(model.alpha_from_sd(sd))
        assert self_intersecting_faces(v, model.faces).sum() == 0, (k, s)
        assert 120 <= head_measures(model, v)["breadth_mm"] <= 185, (k, s)


@pytest.mark.parametrize(
    "n_shapes",
    [pytest.param(5, id="5-shapes"), pytest.param(20, id="20-shapes", marks=pytest.mark.slow)],
)
def test_landmarks_agree_with_dlib_on_random_shapes(model: MorphableModel, n_shapes: int):
    """Shapes at 2 sd, each at yaws -20, -10, 0, 10, 20 (5 key-lit renders a shape; 20
    shapes with `make test-slow`): RMS over all renders within 5% of the inter-ocular
    distance (jawline excluded); the jawline is reported separately."""
    from headfit.models.check import landmark_agreement

    results = []
    for i in range(n_shapes):
        v = model.shape(model.sample_alpha(1000 + i, sd=2.0))
        results += [landmark_agreement(model, v, yaw) for yaw in (-20, -10, 0, 10, 20)]
    assert all(r["found"] for r in results)
    per_render = np.array([r["rms_no_jaw"] for r in results])
    rms = np.sqrt(np.mean(per_render**2))
    jaw = np.sqrt(np.mean([r["rms_jaw"] ** 2 for r in results]))
    print(f"landmarks: RMS {rms:.4f} IOD without jawline, jawline {jaw:.4f} IOD")
    assert rms <= 0.05
    assert np.median(per_render) <= 0.04
    assert np.mean(per_render <= 0.10) >= 0.95  # dlib's own rare misfits aside
    assert jaw <= 0.15


def test_shape_and_landmark_basis_agree(model: MorphableModel):
    alpha = model.sample_alpha(3)
    mean_lm, rows = model.landmark_basis()
    direct = model.landmarks(model.shape(alpha))
    assert np.allclose(mean_lm.ravel() + rows @ alpha, direct.ravel(), atol=1e-6)
    assert np.allclose(model.shape(np.zeros(4)), model.mean)
    with pytest.raises(ValueError):
        model.shape(np.zeros(model.n_components + 1))


def test_prior_sampling_is_seeded(model: MorphableModel):
    a, b = model.sample_alpha(5), model.sample_alpha(5)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, model.sample_alpha(6))
    z = model.sample_alpha(7) / np.sqrt(model.eigenvalues)
    assert 0.5 < z.std() < 1.5


def test_submesh_of_each_region(model: MorphableModel):
    for name in ("face", "scalp_top", "ears", "neck"):
        v, f = model.submesh(name)
        assert len(v) > 0 and len(f) > 0 and f.max() < len(v)


def test_save_load_round_trip_is_byte_identical(model: MorphableModel, tmp_path: Path):
    a = model.save(tmp_path / "a.npz")
    back = MorphableModel.load(a)
    b = back.save(tmp_path / "b.npz")
    assert a.read_bytes() == b.read_bytes()
    assert np.allclose(back.mean, model.mean, atol=1e-3)
    assert back.provenance["wheel_sha256"] == model.provenance["wheel_sha256"]


def test_provenance_records_the_build(model: MorphableModel):
    prov = json.loads(packaged_model_path().with_suffix(".provenance.json").read_text())
    assert prov["licence"] == "CC0-1.0" and prov["wheel_sha256"]
    assert prov["n_components"] == model.n_components
    assert "prior" in prov and prov["prior"]["variance_kept"] == 0.995
    assert (
        (packaged_model_path().parent / "OPEN_MODEL_LICENSE.txt").read_text().startswith("The open")
    )


def test_sample_cli_writes_meshes(tmp_path: Path, model: MorphableModel):
    import trimesh

    proc = run_cli("model", "sample", "open", "--n", "2", "--seed", "4", "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    files = sorted(tmp_path.glob("*.ply"))
    assert [f.name for f in files] == ["sample_0004.ply", "sample_0005.ply"]
    mesh = trimesh.load(files[0], process=False)
    assert np.allclose(mesh.vertices, model.shape(model.sample_alpha(4)), atol=1e-3)
    assert len(mesh.faces) == len(model.faces)


def test_bad_model_files_name_file_and_key(tmp_path: Path):
    from headfit.core.errors import InputError

    with pytest.raises(InputError, match="model file not found"):
        MorphableModel.load(tmp_path / "none.npz")
    (tmp_path / "junk.npz").write_text("junk")
    with pytest.raises(InputError, match="junk.npz: not a readable model NPZ"):
        MorphableModel.load(tmp_path / "junk.npz")
    np.savez(tmp_path / "partial.npz", mean=np.zeros((3, 3)))
    with pytest.raises(InputError, match="partial.npz: missing key 'U'"):
        MorphableModel.load(tmp_path / "partial.npz")
    m = load_model("open")
    np.savez(
        tmp_path / "wrong.npz",
        mean=m.mean,
        U=m.U[:-3],
        eigenvalues=m.eigenvalues,
        faces=m.faces,
        landmark_faces=m.landmark_faces,
        landmark_bary=m.landmark_bary,
    )
    with pytest.raises(InputError, match="wrong.npz: U: expected"):
        MorphableModel.load(tmp_path / "wrong.npz")
    proc = run_cli("model", "info", str(tmp_path / "partial.npz"))
    assert proc.returncode == 2 and "missing key 'U'" in proc.stderr
