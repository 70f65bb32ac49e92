"""The bad-input suite: each case runs a stage as a user would (the `headfit` CLI),
and checks the exit status, that the one error line names the input and the
problem, that there is no traceback, and that nothing that looks complete is left.

More cases live beside the code they test: the frames stage's unreadable, empty,
truncated, too-short and unsupported inputs (test_frames.py), sample sheets with
duplicate ids, missing paths, unsafe characters and unknown columns
(test_samples.py), out-of-range and unknown config values (test_workflow.py,
test_frames.py, test_fit.py), no face, too few frontal frames and a missing ONNX
model (test_landmarks.py), corrupt RealSense recordings (test_realsense.py),
textureless and too few frames for SfM and a tiny G (test_recon.py), model files in
unknown formats (test_model_io.py) and bad annotation points (test_synth.py). The
README lists them all.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import run_cli
from media import write_video

from headfit.core.cameras import load_model
from headfit.core.geometry import umeyama
from headfit.recon.truth import reconstruction_poses

BUDDHA = Path(__file__).resolve().parents[2] / "shared" / "data" / "buddha" / "images"


def expect_error(args: list[str], *needles: str, absent: tuple[Path, ...] = ()) -> str:
    """Run `headfit args`; it must fail with one error line holding every needle."""
    proc = run_cli(*args)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if " error: " in ln]
    assert len(lines) == 1, proc.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]
    for p in absent:
        assert not p.exists(), f"{p} was left behind"
    return lines[0]


def _video(path: Path, frame, n: int = 40, size=(320, 240)) -> Path:
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30, size)
    for i in range(n):
        w.write(frame(i))
    w.release()
    return path


def _frames(tmp_path: Path, src: Path, n: int = 12) -> Path:
    out = tmp_path / "v"
    r = run_cli("frames", "--input", str(src), "--out-dir", str(out), "--n-frames", str(n))
    assert r.returncode == 0, r.stderr
    return out


# --- videos ------------------------------------------------------------------


_STILL = cv2.GaussianBlur(
    np.random.default_rng(0).integers(0, 255, (240, 320, 3), dtype=np.uint8), (5, 5), 0
)
CONTENT = {  # name: (every frame, the problem named)
    "an all-black video": (np.zeros((240, 320, 3), np.uint8), "every sampled frame is blank"),
    "a still image repeated": (_STILL, "every sampled frame shows the same picture"),
}


@pytest.mark.parametrize("case", sorted(CONTENT))
def test_videos_with_nothing_to_reconstruct(tmp_path: Path, case: str):
    frame, problem = CONTENT[case]
    src = _video(tmp_path / "v.mp4", lambda i: frame)
    out = tmp_path / "out"
    expect_error(
        ["frames", "--input", str(src), "--out-dir", str(out)],
        str(src),
        problem,
        absent=(out / "frames.json", out / "frames"),
    )


def test_a_video_with_no_face(tmp_path: Path):
    v = _frames(tmp_path, write_video(tmp_path / "v.mp4", n=40))
    out = v / "landmarks.json"
    expect_error(
        ["landmarks", "--frames", str(v / "frames"), "--out", str(out), "--video", "s1/v1"],
        "s1/v1",
        "no face",
        absent=(out,),
    )


@pytest.mark.skipif(not BUDDHA.is_dir(), reason="the Buddha photos are not here")
def test_frames_that_split_into_several_sfm_models(tmp_path: Path):
    """Two sides of the statue with little in between: with plain matches one side
    registers at most (the other forms a separate model, or none: COLMAP needs 10
    frames for a model), and the error says how many frames did. Guided matching
    (a photo set's default when frames are left out) finds the matches between the
    sides: 13 of the 18 register, where the reference cameras put them."""
    photos = tmp_path / "photos"
    photos.mkdir()
    for i in [*range(1, 11), *range(36, 44)]:
        shutil.copy(BUDDHA / f"{i:05d}.jpg", photos / f"{i:05d}.jpg")
    args = ["--input", str(photos), "--out-dir", str(tmp_path / "v"), "--n-frames", "18"]
    r = run_cli("frames", *args, "--min-frames", "10", "--max-side", "640")
    assert r.returncode == 0, r.stderr
    sfm = tmp_path / "v" / "sfm"
    frames = tmp_path / "v" / "frames"
    expect_error(
        [
            "sfm",
            "--frames",
            str(frames),
            "--out-dir",
            str(sfm),
            "--threads",
            "2",
            "--min-registered-fraction",
            "0.7",
            "--photo-guided-matching",
            "never",
        ],
        str(frames),
        "of 18 frames",
        "below min_registered_fraction 70%",
        absent=(sfm / "summary.json", sfm / "model"),
    )
    guided = tmp_path / "v" / "sfm_guided"
    r = run_cli("sfm", "--frames", str(frames), "--out-dir", str(guided), "--threads", "2")
    assert r.returncode == 0, r.stderr
    summary = json.loads((guided / "summary.json").read_text())
    assert summary["guided_matching"] and summary["registered"] >= 13
    meta = json.loads((tmp_path / "v" / "frames.json").read_text())
    poses = reconstruction_poses(load_model(guided))
    est, ref = [], []
    for f in meta["frames"]:
        if f["file"] in poses:
            P = np.loadtxt(BUDDHA.parent / "cameras" / (Path(f["source_file"]).stem + "_P.txt"))
            ref.append(-np.linalg.solve(P[:, :3], P[:, 3]))
            est.append(-poses[f["file"]][:3, :3].T @ poses[f["file"]][:3, 3])
    est, ref = np.array(est), np.array(ref)
    err = np.linalg.norm(umeyama(est, ref).apply(est) - ref, axis=1)
    size = np.max(np.linalg.norm(ref[:, None] - ref[None], axis=2))
    assert err.max() < 0.01 * size  # both sides, where they are: not a false join


# --- files a stage reads -------------------------------------------------------


def test_an_unreadable_model_file(tmp_path: Path):
    bad = tmp_path / "head.npz"
    bad.write_bytes(b"\x00" * 100)
    expect_error(["model", "info", str(bad)], str(bad), "not a readable model NPZ")


def test_a_model_file_missing_a_key(tmp_path: Path):
    bad = tmp_path / "head.npz"
    np.savez(bad, mean=np.zeros((10, 3)), faces=np.zeros((4, 3), np.int32))
    expect_error(["model", "info", str(bad)], str(bad), "missing key 'U'")


def test_a_model_that_does_not_exist(tmp_path: Path, synth_chain: Path):
    v = synth_chain / "results/syn1/s1"
    out = tmp_path / "fit"
    args = ["stage1", "--mesh", str(v / "mesh/G.ply"), "--sfm", str(v / "sfm")]
    args += ["--landmarks", str(v / "landmarks.json"), "--out-dir", str(out)]
    expect_error(
        [*args, "--model", str(tmp_path / "nosuch.npz")],
        "nosuch.npz",
        "model file not found",
        absent=(out / "stage1.json",),
    )


def test_an_evaluation_with_another_model_than_the_fit(tmp_path: Path, synth_chain: Path):
    """The evaluation reads the meshes the fit wrote; a model other than the one stage 2
    recorded is refused, naming the record, and a missing mesh is named."""
    v = synth_chain / "results/syn1/s1"
    fit = tmp_path / "fit"
    shutil.copytree(v / "fit", fit)
    s2 = json.loads((fit / "stage2.json").read_text())
    s2["model"] = "another-head-model"
    (fit / "stage2.json").write_text(json.dumps(s2))
    out = tmp_path / "metrics.json"
    args = ["evaluate", "--fit-dir", str(fit), "--mesh", str(v / "mesh/G.ply")]
    args += ["--sfm", str(v / "sfm"), "--landmarks", str(v / "landmarks.json")]
    args += ["--frames-meta", str(v / "frames.json"), "--out", str(out)]
    expect_error(args, "stage2.json", "fitted with model 'another-head-model'", absent=(out,))
    shutil.copy(v / "fit" / "stage2.json", fit / "stage2.json")
    (fit / "S_final.ply").unlink()
    expect_error(args, "S_final.ply", "not found: the fit did not write it", absent=(out,))


def test_a_truncated_landmarks_file(tmp_path: Path, synth_chain: Path):
    v = synth_chain / "results/syn1/s1"
    bad = tmp_path / "landmarks.json"
    text = (v / "landmarks.json").read_text()
    bad.write_text(text[: len(text) // 2])
    out = tmp_path / "fit"
    args = ["stage1", "--mesh", str(v / "mesh/G.ply"), "--sfm", str(v / "sfm")]
    expect_error(
        [*args, "--landmarks", str(bad), "--out-dir", str(out)],
        str(bad),
        "not a readable JSON file",
        absent=(out / "stage1.json", out / "S_front.ply"),
    )


def test_a_corrupt_mesh(tmp_path: Path, synth_chain: Path):
    v = synth_chain / "results/syn1/s1"
    bad = tmp_path / "G.ply"
    bad.write_bytes((v / "mesh/G.ply").read_bytes()[:400])  # header and a few vertices
    out = tmp_path / "silhouettes"
    expect_error(
        ["silhouettes", "--mesh", str(bad), "--sfm", str(v / "sfm"), "--out-dir", str(out)],
        str(bad),
        absent=(out,),
    )


def test_a_sample_with_no_registered_frame(tmp_path: Path, synth_chain: Path):
    """An all-pose sample whose frames SfM never registered (another video's): the
    silhouettes stop with one line naming the SfM folder, and write nothing."""
    v = synth_chain / "results/syn1/s1"
    sample = tmp_path / "allpose.json"
    sample.write_text(json.dumps({"sampled": [{"file": "9999.jpg"}]}))
    out = tmp_path / "silhouettes"
    args = ["silhouettes", "--mesh", str(v / "mesh/G.ply"), "--sfm", str(v / "sfm")]
    expect_error(
        [*args, "--allpose", str(sample), "--out-dir", str(out)],
        "none of the 1 sampled frames is registered",
        absent=(out,),
    )
    sample.write_text(json.dumps({"frames": []}))
    expect_error(
        [*args, "--allpose", str(sample), "--out-dir", str(out)],
        "no 'sampled' frames",
        absent=(out,),
    )


def test_an_empty_raw_mesh(tmp_path: Path, synth_chain: Path):
    bad = tmp_path / "mesh_raw.ply"
    bad.write_bytes(b"")
    out = tmp_path / "G.ply"
    expect_error(["mesh", "--mesh-raw", str(bad), "--out", str(out)], str(bad), absent=(out,))


def test_an_sfm_folder_without_a_model(tmp_path: Path, synth_chain: Path):
    v = synth_chain / "results/syn1/s1"
    empty = tmp_path / "sfm"
    empty.mkdir()
    out = tmp_path / "dense"
    expect_error(
        ["dense", "--frames", str(v / "frames"), "--sfm", str(empty), "--out-dir", str(out)],
        str(empty),
        absent=(out / "mesh_raw.ply", out / "summary.json"),
    )


def test_missing_poses_for_the_texture(tmp_path: Path, synth_chain: Path):
    v = synth_chain / "results/syn1/s1"
    out = tmp_path / "texture"
    poses = tmp_path / "poses.json"
    expect_error(
        ["texture", "--mesh", str(v / "fit/S_final.ply"), "--poses", str(poses)]
        + ["--frames", str(v / "frames"), "--out-dir", str(out)],
        str(poses),
        "file not found",
        absent=(out,),
    )


def test_an_annotation_file_naming_a_missing_frame(tmp_path: Path, synth_chain: Path):
    v = synth_chain / "results/syn1/s1"
    ann = json.loads((synth_chain / "results/synth/syn1/s1/truth/annotations.json").read_text())
    ann["measurements"][0]["source_index"] = 999
    bad = tmp_path / "annotations.json"
    bad.write_text(json.dumps(ann))
    out = tmp_path / "metrics.json"
    args = ["evaluate", "--fit-dir", str(v / "fit"), "--mesh", str(v / "mesh/G.ply")]
    args += ["--sfm", str(v / "sfm"), "--landmarks", str(v / "landmarks.json")]
    args += ["--frames-meta", str(v / "frames.json"), "--out", str(out)]
    expect_error(
        [*args, f"--annotations={bad}"],
        str(bad),
        "frame 999 is not in the video, which has 32 frames",
        absent=(out,),
    )


# --- outputs -------------------------------------------------------------------


def test_an_output_folder_that_cannot_be_written(tmp_path: Path):
    src = write_video(tmp_path / "v.mp4", n=40)
    blocker = tmp_path / "results"
    blocker.write_text("a file where the results folder should be")
    out = blocker / "s1" / "v1"
    expect_error(
        ["frames", "--input", str(src), "--out-dir", str(out), "--n-frames", "12"],
        str(blocker),
        "Not a directory",
    )
    assert blocker.read_text().startswith("a file")
