"""Loaders for UHM, FLAME, LYHM and BFM, each on a small file written here in that
format (the real files cannot ship)."""

from __future__ import annotations

import json
import pickle
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from headfit.core.errors import InputError
from headfit.models.loaders import load_any

K = 6


@pytest.fixture(scope="module")
def toy():
    """A sphere-like head (mm) with an orthonormal basis and 68 vertex landmarks."""
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=2, radius=80.0)
    mean = np.asarray(sphere.vertices) * [0.95, 1.2, 1.1]
    faces = np.asarray(sphere.faces)
    rng = np.random.default_rng(0)
    U, _ = np.linalg.qr(rng.standard_normal((mean.size, K)))
    var = np.array([400.0, 150, 90, 40, 20, 5])
    front = np.argsort(-mean[:, 2])  # landmarks on the front
    lm = front[:68].tolist()
    return {"mean": mean, "faces": faces, "U": U, "var": var, "lm": lm}


def _same_model(model, toy, var_tol=1e-6):
    assert np.allclose(model.mean, toy["mean"], atol=1e-4)
    # same subspace and variances (order may follow the variances)
    P_loaded = model.U @ np.diag(model.eigenvalues) @ model.U.T
    P_true = toy["U"] @ np.diag(toy["var"]) @ toy["U"].T
    assert np.allclose(P_loaded, P_true, atol=1e-4 * toy["var"].max())
    assert np.allclose(np.sort(model.eigenvalues), np.sort(toy["var"]), rtol=1e-5)
    assert np.allclose(model.U.T @ model.U, np.eye(model.n_components), atol=1e-6)
    assert np.array_equal(model.faces, toy["faces"])


def _landmark_json(tmp: Path, ids) -> Path:
    p = tmp / "lm.json"
    p.write_text(json.dumps([int(i) for i in ids]))
    return p


def test_uhm_with_explicit_unit(tmp_path, toy):
    unit_mm = 100.0  # file stores decimetres here
    rec = {
        "Mean": (toy["mean"] / unit_mm).ravel(),
        "Eigenvectors": toy["U"],
        "EigenValues": toy["var"] / unit_mm**2,
        "Trilist": toy["faces"],
    }
    (tmp_path / "uhm.pkl").write_bytes(pickle.dumps(rec, protocol=2))
    (tmp_path / "68_land_idxs.pkl").write_bytes(pickle.dumps(np.array(toy["lm"]), protocol=2))
    m = load_any(
        "uhm", tmp_path / "uhm.pkl", landmarks=tmp_path / "68_land_idxs.pkl", unit_mm=unit_mm
    )
    _same_model(m, toy)
    assert np.allclose(m.landmarks(), toy["mean"][toy["lm"]], atol=1e-4)
    assert m.provenance["unit_mm"] == unit_mm
    del rec["Trilist"]
    (tmp_path / "bad.pkl").write_bytes(pickle.dumps(rec, protocol=2))
    with pytest.raises(InputError, match=r"bad.pkl: missing key 'Trilist'"):
        load_any("uhm", tmp_path / "bad.pkl", landmarks=tmp_path / "68_land_idxs.pkl", unit_mm=1.0)


def _chumpy_pickle(obj) -> bytes:
    """Pickle `obj` with arrays wrapped as chumpy would: class `chumpy.ch.Ch`, its
    state a dict whose `x` is the array (chumpy's __getstate__)."""
    chumpy = types.ModuleType("chumpy")
    ch = types.ModuleType("chumpy.ch")

    class Ch:
        def __init__(self, x):
            self.x = x
            self._dirty_vars = set()
            self._itr = None
            self._depends_on_deps = {}
            self._make_dense = False
            self._make_sparse = False

        def __getstate__(self):
            return dict(self.__dict__)

    Ch.__module__ = "chumpy.ch"
    Ch.__qualname__ = "Ch"
    ch.Ch = Ch
    sys.modules["chumpy"], sys.modules["chumpy.ch"] = chumpy, ch
    try:
        wrapped = {
            k: Ch(v) if k in ("v_template", "shapedirs", "posedirs") else v for k, v in obj.items()
        }
        return pickle.dumps(wrapped, protocol=2)
    finally:
        del sys.modules["chumpy"], sys.modules["chumpy.ch"]


def test_flame_without_chumpy(tmp_path, toy):
    V = len(toy["mean"])
    sd = np.sqrt(toy["var"])
    shape_dirs = (toy["U"] * sd).reshape(V, 3, K) / 1000.0  # metres per sd
    expr = np.random.default_rng(1).standard_normal((V, 3, 2)) * 1e-4
    rec = {
        "v_template": toy["mean"] / 1000.0,
        "shapedirs": np.concatenate([shape_dirs, expr], axis=2),
        "posedirs": np.zeros((V, 3, 4)),
        "f": toy["faces"].astype(np.uint32),
        "kintree_table": np.zeros((2, 5), dtype=np.int64),
        "bs_style": "lbs",
    }
    data = _chumpy_pickle(rec)
    assert b"chumpy.ch" in data
    (tmp_path / "generic_model.pkl").write_bytes(data)
    emb = {"lmk_face_idx": np.arange(51) * 3, "lmk_b_coords": np.tile([0.2, 0.3, 0.5], (51, 1))}
    (tmp_path / "emb.pkl").write_bytes(pickle.dumps(emb, protocol=2))
    masks = {
        k: np.arange(i * 10, i * 10 + 10)
        for i, k in enumerate(("face", "scalp", "left_ear", "right_ear", "neck"))
    }
    (tmp_path / "masks.pkl").write_bytes(pickle.dumps(masks, protocol=2))
    assert "chumpy" not in sys.modules
    m = load_any(
        "flame",
        tmp_path / "generic_model.pkl",
        embedding=tmp_path / "emb.pkl",
        masks=tmp_path / "masks.pkl",
        n_shape=K,
    )
    assert "chumpy" not in sys.modules
    _same_model(m, toy)
    assert not m.landmark_valid[:17].any() and m.landmark_valid[17:].all()
    f = toy["faces"][emb["lmk_face_idx"][0]]
    assert np.allclose(
        m.landmarks()[17], (toy["mean"][f] * [[0.2], [0.3], [0.5]]).sum(0), atol=1e-4
    )
    assert m.regions["ears"].sum() == 20 and m.regions["scalp_top"].sum() == 10


def test_flame_unpickler_refuses_other_code(tmp_path):
    (tmp_path / "evil.pkl").write_bytes(pickle.dumps({"v_template": Path("x")}, protocol=2))
    with pytest.raises(InputError, match="refusing to load"):
        load_any("flame", tmp_path / "evil.pkl", embedding=tmp_path / "evil.pkl")


def test_lyhm_mat(tmp_path, toy):
    from scipy.io import savemat

    savemat(
        tmp_path / "lyhm.mat",
        {
            "shp": {"mu": toy["mean"].ravel(), "eigVec": toy["U"], "eigVal": toy["var"]},
            "tri": {"faces": toy["faces"] + 1},
        },
    )
    lm = _landmark_json(tmp_path, toy["lm"])
    m = load_any("lyhm", tmp_path / "lyhm.mat", landmarks=lm)
    _same_model(m, toy)
    assert m.provenance["has_scalp"]
    savemat(
        tmp_path / "bad.mat",
        {
            "shp": {"mu": toy["mean"].ravel(), "eigVal": toy["var"]},
            "tri": {"faces": toy["faces"] + 1},
        },
    )
    with pytest.raises(InputError, match=r"bad.mat: missing key 'eigVec'"):
        load_any("lyhm", tmp_path / "bad.mat", landmarks=lm)


def test_bfm2009_mat_in_micrometres(tmp_path, toy):
    from scipy.io import savemat

    savemat(
        tmp_path / "01_MorphableModel.mat",
        {
            "shapeMU": (toy["mean"] * 1000.0).reshape(-1, 1),
            "shapePC": toy["U"],
            "shapeEV": (np.sqrt(toy["var"]) * 1000.0).reshape(-1, 1),
            "tl": toy["faces"] + 1,
        },
    )
    lm = _landmark_json(tmp_path, toy["lm"])
    m = load_any("bfm2009", tmp_path / "01_MorphableModel.mat", landmarks=lm)
    _same_model(m, toy)
    assert not m.provenance["has_scalp"] and not m.regions["scalp_top"].any()
    savemat(
        tmp_path / "short.mat",
        {
            "shapeMU": (toy["mean"] * 1000.0).reshape(-1, 1),
            "shapePC": toy["U"][:-3],
            "shapeEV": np.sqrt(toy["var"]),
            "tl": toy["faces"] + 1,
        },
    )
    with pytest.raises(InputError, match=r"short.mat: shapePC: expected"):
        load_any("bfm2009", tmp_path / "short.mat", landmarks=lm)


def test_bfm2017_h5(tmp_path, toy):
    import h5py

    path = tmp_path / "model2017.h5"
    with h5py.File(path, "w") as f:
        f["shape/model/mean"] = toy["mean"].ravel()
        f["shape/model/pcaBasis"] = toy["U"]
        f["shape/model/pcaVariance"] = toy["var"]
        f["shape/representer/cells"] = toy["faces"].T
        f["shape/representer/points"] = toy["mean"].T
    lm = _landmark_json(tmp_path, toy["lm"])
    _same_model(load_any("bfm2017", path, landmarks=lm), toy)
    with h5py.File(tmp_path / "bad.h5", "w") as f:
        f["shape/model/mean"] = toy["mean"].ravel()
    with pytest.raises(InputError, match=r"bad.h5: missing key 'shape/model/pcaBasis'"):
        load_any("bfm2017", tmp_path / "bad.h5", landmarks=lm)


def test_unknown_format_and_bad_landmarks(tmp_path, toy):
    with pytest.raises(InputError, match="unknown model format 'smpl'"):
        load_any("smpl", tmp_path / "x")
    (tmp_path / "lm.json").write_text(json.dumps([1, 2, 3]))
    from scipy.io import savemat

    savemat(
        tmp_path / "l.mat",
        {
            "shp": {"mu": toy["mean"].ravel(), "eigVec": toy["U"], "eigVal": toy["var"]},
            "tri": {"faces": toy["faces"] + 1},
        },
    )
    with pytest.raises(InputError, match="expected 68 landmark vertex indices, got 3"):
        load_any("lyhm", tmp_path / "l.mat", landmarks=tmp_path / "lm.json")


def test_convert_cli_round_trip(tmp_path, toy):
    from conftest import run_cli
    from scipy.io import savemat

    from headfit.models.model import MorphableModel

    savemat(
        tmp_path / "lyhm.mat",
        {
            "shp": {"mu": toy["mean"].ravel(), "eigVec": toy["U"], "eigVal": toy["var"]},
            "tri": {"faces": toy["faces"] + 1},
        },
    )
    lm = _landmark_json(tmp_path, toy["lm"])
    out = tmp_path / "lyhm.npz"
    proc = run_cli(
        "model",
        "convert",
        "lyhm",
        str(tmp_path / "lyhm.mat"),
        "--landmarks",
        str(lm),
        "--out",
        str(out),
    )
    assert proc.returncode == 0, proc.stderr
    _same_model(MorphableModel.load(out), toy)
    proc = run_cli(
        "model",
        "convert",
        "uhm",
        str(tmp_path / "lyhm.mat"),
        "--landmarks",
        str(lm),
        "--out",
        str(out),
    )
    assert proc.returncode == 2 and "--unit-mm is required" in proc.stderr
