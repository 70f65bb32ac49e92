"""The QC verdict (`headfit.qc`): its figures on shapes measured by hand, its rules,
its config, and faults injected into the tests' small synthetic capture."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh
import yaml
from conftest import ROOT, run_cli

from headfit.core.errors import ConfigError
from headfit.evaluate import qc


# -- figures --------------------------------------------------------------------------------
def test_azimuth_coverage_of_a_full_and_a_partial_orbit():
    up = np.array([0.0, 1.0, 0.0])
    az = np.radians(np.arange(0, 360, 10))
    ring = np.stack([np.cos(az), 0.3 * np.ones_like(az), np.sin(az)], axis=1) * 3
    assert qc.azimuth_coverage_deg(ring, np.zeros(3), up) == pytest.approx(350.0)
    arc = ring[:7]  # 0..60 degrees
    assert qc.azimuth_coverage_deg(arc, np.zeros(3), up) == pytest.approx(60.0)
    # about another up axis the same cameras span nothing like it
    assert qc.azimuth_coverage_deg(ring, np.zeros(3), np.array([1.0, 0, 0])) < 200


def test_g_scale_and_coverage_on_spheres():
    g = trimesh.creation.icosphere(subdivisions=4, radius=100.0)
    head = trimesh.creation.icosphere(subdivisions=3, radius=125.0).vertices
    assert qc.g_scale(head, np.zeros(3), g.vertices, g.faces) == pytest.approx(0.8, abs=0.01)
    # half of G: the half it has still measures the scale
    keep = g.vertices[:, 0] > 0
    faces = g.faces[keep[g.faces].all(axis=1)]
    index = np.cumsum(keep) - 1
    half_v, half_f = g.vertices[keep], index[faces]
    assert qc.g_scale(head, np.zeros(3), half_v, half_f) == pytest.approx(0.8, abs=0.01)
    right = head * 0.8  # on G
    assert qc.g_coverage(right, g.vertices, g.faces, 2.0) == pytest.approx(1.0)
    assert qc.g_coverage(right, half_v, half_f, 2.0) == pytest.approx(0.5, abs=0.05)


def test_frame_quality_sees_blur_and_exposure(tmp_path: Path):
    rng = np.random.default_rng(0)
    img = (rng.random((480, 640)) * 255).astype(np.uint8)
    img = cv2.GaussianBlur(img, (0, 0), 1.0)
    cv2.imwrite(str(tmp_path / "sharp.png"), img)
    cv2.imwrite(str(tmp_path / "blurred.png"), cv2.GaussianBlur(img, (0, 0), 6.0))
    cv2.imwrite(str(tmp_path / "dark.png"), img // 12)
    sharp = qc.frame_quality(tmp_path, ["sharp.png"])
    blurred = qc.frame_quality(tmp_path, ["blurred.png"])
    assert blurred["sharpness"] < sharp["sharpness"] / 5
    assert qc.frame_quality(tmp_path, ["sharp.png", "dark.png"])["badly_exposed_share"] == 0.5


# -- rules and config -----------------------------------------------------------------------
GOOD = {
    "registered_fraction": 1.0,
    "reprojection_error_px": 0.5,
    "azimuth_coverage_deg": 340.0,
    "face_disagreement": 0.0,
    "stage1_rms_iod": 0.03,
    "stage2_rms_iod": 0.02,
    "g_coverage": 0.95,
    "g_scale": 1.01,
    "outer_g_scale": 0.99,
    "face_to_G_mm": 1.2,
    "chamfer_G_mm": 3.0,
    "outer_chamfer_G_mm": 1.5,
    "hair_thickness_mean_mm": 12.0,
    "hair_spike_share": 0.01,
    "scalp_features": 200,
    "sitter_motion_mm": 1.5,
    "sharpness": 15.0,
    "badly_exposed_share": 0.0,
}


def test_judge_levels_and_reasons():
    cfg = qc.QcConfig()
    assert qc.judge(GOOD, cfg) == ("ok", [])
    # S_final's scalp far from G is the hair over it: not judged; S_outer's is
    assert qc.judge(dict(GOOD, chamfer_G_mm=25.0), cfg) == ("ok", [])
    verdict, reasons = qc.judge(dict(GOOD, outer_chamfer_G_mm=9.0), cfg)
    assert verdict == "check" and reasons[0]["figure"] == "outer_chamfer_G_mm"
    assert (
        "S_outer's scalp far from G: outer_chamfer_G_mm 9, above qc.max_chamfer_g_mm=8"
        in (reasons[0]["reason"])
    )
    # the hair layer: too thick, spikes, a face off G, S_outer at the wrong size
    for figure, value, words in (
        ("hair_thickness_mean_mm", 55.0, "thicker than hair"),
        ("hair_spike_share", 0.2, "made of spikes"),
        ("face_to_G_mm", 7.0, "S_final's face far from G"),
        ("outer_g_scale", 0.9, "outer_g_scale 0.900, off by 0.1"),
    ):
        verdict, reasons = qc.judge(dict(GOOD, **{figure: value}), cfg)
        assert verdict == "check" and len(reasons) == 1 and words in reasons[0]["reason"], (
            figure,
            reasons,
        )
    verdict, reasons = qc.judge(dict(GOOD, g_scale=1.3, sharpness=1.0), cfg)
    assert verdict == "failed"
    assert [(r["figure"], r["level"]) for r in reasons] == [
        ("g_scale_error", "failed"),
        ("sharpness", "check"),
    ]
    assert "wrong scale" in reasons[0]["reason"] and "g_scale 1.300" in reasons[0]["reason"]


def test_the_sitter_s_motion_is_named_in_mm():
    cfg = qc.QcConfig()
    verdict, reasons = qc.judge(dict(GOOD, sitter_motion_mm=14.7), cfg)
    assert verdict == "check" and len(reasons) == 1
    assert reasons[0]["reason"].startswith("the sitter moved by 14.7 mm relative to the room")
    assert "above qc.max_sitter_motion_mm=10" in reasons[0]["reason"]
    verdict, reasons = qc.judge(dict(GOOD, sitter_motion_mm=55.0), cfg)
    assert verdict == "failed" and reasons[0]["bound"] == cfg.fail_sitter_motion_mm
    # from the SfM summary: shifts in the model's units over stage 2's scale (SfM
    # units per mm); imported or room cameras measured nothing; an older summary
    # lacks the figure
    figures: dict = {}

    def put(name, value, src):
        figures[name] = value

    stage2 = {"T": {"scale": 0.02, "matrix": (0.02 * np.eye(4)).tolist()}}
    motion = {"shift_p95": 0.1, "shift_max": 0.12, "turn_p95_deg": 1.5}
    qc.motion_figures({"head_frame": {"used": "head", "motion": motion}}, stage2, put)
    assert figures == {"sitter_motion_mm": 5.0, "sitter_turn_deg": 1.5}
    figures.clear()
    qc.motion_figures({"head_frame": {"used": "imported"}}, stage2, put)
    assert figures == {}
    qc.motion_figures({"registered_fraction": 1.0}, stage2, put)
    assert figures == {"sitter_motion_mm": None}
    with pytest.raises(ConfigError, match="max_sitter_motion_mm must be at most"):
        qc.QcConfig(max_sitter_motion_mm=50.0)


def test_a_missing_figure_is_check_naming_it():
    verdict, reasons = qc.judge(dict(GOOD, stage1_rms_iod=None), qc.QcConfig())
    assert verdict == "check"
    assert reasons == [
        {
            "figure": "stage1_rms_iod",
            "level": "check",
            "value": None,
            "reason": "stage1_rms_iod is missing (an older or partial results folder)",
        }
    ]


def test_bad_qc_config_is_named():
    with pytest.raises(ConfigError, match="qc.include='some'"):
        qc.QcConfig(include="some")
    with pytest.raises(ConfigError, match="qc.min_g_coverage=1.5: a share"):
        qc.QcConfig(min_g_coverage=1.5, fail_g_coverage=0.4)
    with pytest.raises(ConfigError, match="qc.max_chamfer_g_mm must be at most"):
        qc.QcConfig(max_chamfer_g_mm=30.0)


def test_qc_schema_defaults_equal_the_dataclass():
    schema = yaml.safe_load((ROOT / "workflow/schemas/config.schema.yaml").read_text())
    props = schema["properties"]["qc"]["properties"]
    want = {f.name: f.default for f in dataclasses.fields(qc.QcConfig)}
    assert {k: v["default"] for k, v in props.items()} == want


def test_an_unknown_qc_key_is_named_by_the_config_check(workdir: Path):
    from conftest import run_snakemake

    cfg = workdir / "config" / "config.yaml"
    cfg.write_text(cfg.read_text() + "qc:\n  max_chamfer_mm: 5\n")
    proc = run_snakemake(workdir, "-n")
    assert proc.returncode != 0 and "max_chamfer_mm" in proc.stdout + proc.stderr


# -- faults injected into the tests' small synthetic capture --------------------------------
def _copy(video: Path, dest: Path) -> Path:
    shutil.copytree(
        video, dest, ignore=shutil.ignore_patterns("dense", "texture", "overlays", "plots")
    )
    return dest


def _qc(video_dir: Path) -> dict:
    r = run_cli("qc", "--video-dir", str(video_dir), "--out", str(video_dir / "qc.json"))
    assert r.returncode == 0, r.stderr
    return json.loads((video_dir / "qc.json").read_text())


def _figures(rec: dict) -> set[str]:
    return {r["figure"] for r in rec["reasons"]}


@pytest.fixture(scope="module")
def baseline(synth_chain: Path) -> tuple[Path, dict]:
    video = synth_chain / "results/syn1/s1"
    return video, json.loads((video / "qc.json").read_text())


def test_the_partial_orbit_fails_naming_the_orbit(baseline):
    """The tests' capture is a 60-degree orbit over the face: its scalp was never seen,
    so QC fails it for that reason (the workflow still writes its tables)."""
    _, rec = baseline
    assert rec["verdict"] == "failed"
    orbit = next(r for r in rec["reasons"] if r["figure"] == "azimuth_coverage_deg")
    assert orbit["level"] == "failed" and 55 < orbit["value"] < 70
    assert "only part of the orbit" in orbit["reason"]
    # the faults below are not there
    assert not _figures(rec) & {"face_disagreement", "g_coverage", "g_scale_error", "sharpness"}
    assert rec["figures"]["stage1_rms_iod"] < 0.05 and rec["figures"]["g_coverage"] > 0.8


def test_stage2_rms_is_read_at_the_iterate_stage_2_kept(baseline, tmp_path: Path):
    v = _copy(baseline[0], tmp_path / "v")
    path = v / "fit/stage2.json"
    s2 = json.loads(path.read_text())
    rows = s2["residuals"]
    for i, r in enumerate(rows):  # each iterate's landmark RMS told apart
        r["landmarks_rms_px"] = 1.0 + i
    s2["chosen_iteration"] = 2
    path.write_text(json.dumps(s2))
    first = _qc(v)["figures"]["stage2_rms_iod"]
    s2["chosen_iteration"] = len(rows) - 1
    path.write_text(json.dumps(s2))
    last = _qc(v)["figures"]["stage2_rms_iod"]
    assert last / first == pytest.approx(len(rows) / 3.0, rel=5e-3)  # figures: 4 decimals


def test_fault_blurred_frames(baseline, tmp_path: Path):
    v = _copy(baseline[0], tmp_path / "v")
    for p in (v / "frames").glob("*.jpg"):
        cv2.imwrite(str(p), cv2.GaussianBlur(cv2.imread(str(p)), (0, 0), 6.0))
    rec = _qc(v)
    assert "sharpness" in _figures(rec)
    assert any("the frames are blurred" in r["reason"] for r in rec["reasons"])


def test_fault_g_cut_to_a_fragment(baseline, tmp_path: Path):
    from headfit.core.meshio import read_mesh, write_ply

    v = _copy(baseline[0], tmp_path / "v")
    gv, gf = read_mesh(v / "mesh/G.ply")
    d = np.linalg.norm(gv - gv[0], axis=1)
    keep = d < np.quantile(d, 0.15)
    index = np.cumsum(keep) - 1
    write_ply(v / "mesh/G.ply", gv[keep], index[gf[keep[gf].all(axis=1)]])
    rec = _qc(v)
    r = next(r for r in rec["reasons"] if r["figure"] == "g_coverage")
    assert r["level"] == "failed" and "fragment" in r["reason"]


def test_fault_a_fit_at_the_wrong_scale(baseline, tmp_path: Path):
    """S_final 25% too large about its centre, then evaluated again as the rule does."""
    from headfit.core.meshio import read_mesh, write_ply
    from headfit.fit.records import sim_from_record
    from headfit.models.model import load_model

    v = _copy(baseline[0], tmp_path / "v")
    s2 = json.loads((v / "fit/stage2.json").read_text())
    T = sim_from_record(s2["T"])
    c = T.apply(load_model("open").shape(np.asarray(s2["alpha_final"]))).mean(axis=0)
    M = np.asarray(s2["T"]["matrix"])
    M[:3, :3] *= 1.25
    M[:3, 3] = c + 1.25 * (M[:3, 3] - c)
    s2["T"] = {"matrix": M.tolist(), "scale": T.s * 1.25}
    (v / "fit/stage2.json").write_text(json.dumps(s2))
    # the fit writes its SfM-space mesh with that transform: QC reads the mesh
    sv, sf = read_mesh(v / "fit/S_final_sfm.ply")
    write_ply(v / "fit/S_final_sfm.ply", c + 1.25 * (sv - c), sf)
    r = run_cli(
        *("evaluate", "--fit-dir", str(v / "fit"), "--mesh", str(v / "mesh/G.ply")),
        *("--sfm", str(v / "sfm"), "--landmarks", str(v / "landmarks.json")),
        *("--frames-meta", str(v / "frames.json"), "--out", str(v / "eval/metrics.json")),
    )
    assert r.returncode == 0, r.stderr
    rec = _qc(v)
    r = next(r for r in rec["reasons"] if r["figure"] == "g_scale_error")
    assert r["level"] == "failed" and "wrong scale" in r["reason"]
    assert rec["figures"]["g_scale"] == pytest.approx(0.8, abs=0.05)


def test_fault_another_face_in_half_the_fit_frames(baseline, tmp_path: Path):
    """Every other fit frame's face replaced by a smaller face beside the head (a
    poster): stage 1 rejects them and still fits, and QC says how many there were."""
    v = _copy(baseline[0], tmp_path / "v")
    lm = json.loads((v / "landmarks.json").read_text())
    bad = set(lm["fit"][::2][: len(lm["fit"]) // 2])
    for f in lm["frames"]:
        if f["file"] in bad:
            pts = (np.asarray(f["face"]["points"]) * 0.5 + [330.0, 20.0]).tolist()
            f["face"]["points"] = pts
            f["candidates"] = [dict(f["candidates"][0], points=pts)]
    (v / "landmarks.json").write_text(json.dumps(lm))
    r = run_cli(
        *("stage1", "--mesh", str(v / "mesh/G.ply"), "--sfm", str(v / "sfm")),
        *("--landmarks", str(v / "landmarks.json"), "--out-dir", str(v / "fit")),
    )
    assert r.returncode == 0, r.stderr
    rec = _qc(v)
    r = next(r for r in rec["reasons"] if r["figure"] == "face_disagreement")
    assert r["level"] == "check" and "another face" in r["reason"]
    assert r["value"] == pytest.approx(len(bad) / len(lm["fit"]), abs=1e-3)


def test_frames_dropped_by_a_tighter_bound_are_not_another_face(baseline, tmp_path: Path):
    """Stage 1's consensus drops half the fit frames: beyond its loosest bound (12% of
    the IOD) they count as faces that disagree, within it (the subject's face with
    worse points, left out by a tighter bound) they do not."""
    v = _copy(baseline[0], tmp_path / "v")
    fit = json.loads((v / "landmarks.json").read_text())["fit"]
    path = v / "fit/stage1.json"
    s1 = json.loads(path.read_text())
    half = fit[::2]
    for rms in (0.07, 0.2):
        s1["dropped_frames"] = [{"file": f, "rms_iod": rms, "bound_iod": 0.06} for f in half]
        path.write_text(json.dumps(s1))
        value = _qc(v)["figures"]["face_disagreement"]
        assert value == (pytest.approx(len(half) / len(fit), abs=1e-3) if rms > 0.12 else 0.0)


def test_livia_as_fitted_before_the_robust_stage_1_is_not_ok():
    """Livia pass 1's figures as the workflow wrote them before the subject check
    (stage 1 at 233 px on 1280x1920 frames, S_final 32 mm from G)."""
    figures = dict(
        GOOD,
        registered_fraction=26 / 38,
        stage1_rms_iod=233.0 / 290.0,  # IOD about 290 px in those frames
        outer_chamfer_G_mm=32.0,
    )
    verdict, reasons = qc.judge(figures, qc.QcConfig())
    assert verdict == "failed"
    assert {r["figure"] for r in reasons} >= {"stage1_rms_iod", "outer_chamfer_G_mm"}
