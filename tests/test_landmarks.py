"""The landmarks stage on synthetic frames with known landmarks, a second face,
no face, and a resumed run."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import run_cli

from headfit.capture import frames
from headfit.core.errors import HeadfitError
from headfit.faces import landmarks
from headfit.models.model import NON_JAWLINE
from headfit.synth import synth


@pytest.fixture(scope="module")
def video(tmp_path_factory, frontal_synth) -> Path:
    """12 frames of a partial orbit over the face (yaw about -35..35), 1080p."""
    out = tmp_path_factory.mktemp("lm") / "v"
    out.mkdir(parents=True)
    (out / "synth").symlink_to(frontal_synth[1])
    frames.run(out / "synth" / "video.mp4", out, frames.FramesConfig(n_frames=12, min_frames=10))
    return out


def test_faces_landmarks_yaw_and_split(video: Path):
    path = landmarks.run(video / "frames", video / "landmarks.json")
    rec = json.loads(path.read_text())
    truth = synth.load_truth(video / "synth")
    yaws = np.array([f["yaw_deg"] for f in truth["frames"]])
    near = [r for r in rec["frames"] if abs(yaws[r["index"]]) <= 30]
    assert sum(r["face"] is not None for r in near) / len(near) >= 0.9
    errs = []
    for r in rec["frames"]:
        if r["face"] is None:
            continue
        gt = np.array(truth["landmarks"][r["index"]]["points"])
        pts = np.array(r["face"]["points"])
        iod = np.linalg.norm(gt[36] - gt[45])
        errs.append(np.sqrt(np.mean(np.sum((pts - gt)[NON_JAWLINE] ** 2, axis=1))) / iod)
        # dlib's points flatten towards profile, so the PnP yaw underestimates there
        tol = 15 if abs(yaws[r["index"]]) <= 35 else 25
        assert abs(r["face"]["yaw_deg"] - yaws[r["index"]]) < tol
    assert np.sqrt(np.mean(np.square(errs))) < 0.07
    # deterministic alternating split of the frontal frames
    assert rec["fit"] == rec["frontal"][0::2] and rec["withheld"] == rec["frontal"][1::2]
    assert set(rec["fit"]).isdisjoint(rec["withheld"])
    assert len(rec["frontal"]) >= 6


def _iou(a: list[int], b: list[int]) -> float:
    w = max(0, min(a[2], b[2]) - max(a[0], b[0]))
    h = max(0, min(a[3], b[3]) - max(a[1], b[1]))
    area = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1])
    return w * h / (area - w * h)


def test_second_face_is_not_taken(video: Path, tmp_path: Path):
    """Paste a smaller copy of the subject's face (a poster) into every frame."""
    src = (
        json.loads((video / "landmarks.json").read_text())
        if (video / "landmarks.json").exists()
        else json.loads(landmarks.run(video / "frames", video / "landmarks.json").read_text())
    )
    folder = tmp_path / "frames"
    folder.mkdir()
    for r in src["frames"]:
        img = cv2.imread(str(video / "frames" / r["file"]))
        if r["face"] is not None:
            x0, y0, x1, y1 = r["face"]["box"]
            pad = (x1 - x0) // 3
            crop = img[max(0, y0 - pad) : y1 + pad, max(0, x0 - pad) : x1 + pad]
            poster = cv2.resize(crop, None, fx=0.6, fy=0.6)
            img[40 : 40 + poster.shape[0], 40 : 40 + poster.shape[1]] = poster
        cv2.imwrite(str(folder / r["file"]), img)
    out = json.loads(landmarks.run(folder, tmp_path / "landmarks.json").read_text())
    two = 0
    for a, b in zip(src["frames"], out["frames"], strict=True):
        if a["face"] is None or b["face"] is None:
            continue
        two += b["n_faces"] >= 2
        # the same face, not the poster (top left, IoU 0 with the subject); not the
        # same box to the pixel: re-encoding the frame moves a weak detection's yaw
        # across refine_max_yaw (frame 10: 24.0 -> 25.2 degrees), and its box is then
        # not redrawn
        assert _iou(a["face"]["box"], b["face"]["box"]) >= 0.6, (a["file"], b["face"]["box"])
    assert two >= 3  # the poster was detected in several frames, and never chosen


def test_no_face_anywhere_is_an_error(tmp_path: Path):
    folder = tmp_path / "frames"
    folder.mkdir()
    rng = np.random.default_rng(0)
    for i in range(8):
        cv2.imwrite(str(folder / f"{i:04d}.jpg"), rng.integers(0, 255, (240, 320, 3), np.uint8))
    proc = run_cli(
        "landmarks",
        "--frames",
        str(folder),
        "--out",
        str(tmp_path / "l.json"),
        "--video",
        "subjX/visit1",
    )
    assert proc.returncode == 2
    assert "subjX/visit1: no face found in any of 8 frames" in proc.stderr
    assert not (tmp_path / "l.json").exists()


def test_too_few_frontal_frames_is_an_error(video: Path, tmp_path: Path):
    with pytest.raises(
        HeadfitError, match=r"only \d+ frontal frames .* fewer than landmarks.min_frontal=50"
    ):
        landmarks.run(
            video / "frames", tmp_path / "l.json", landmarks.LandmarksConfig(min_frontal=50)
        )
    assert not (tmp_path / "l.json").exists()


def test_resume_reuses_cached_detections(video: Path, tmp_path: Path, monkeypatch):
    out = tmp_path / "landmarks.json"
    first = json.loads(landmarks.run(video / "frames", out).read_text())
    cache = out.with_name("landmarks_cache.jsonl")
    lines = cache.read_text().splitlines()
    assert len(lines) == 13  # header + one line per frame
    # a kill after 5 frames, in the middle of writing the 6th
    cache.write_text("\n".join(lines[:6]) + "\n" + lines[6][:20])
    out.unlink()
    calls = []
    real = landmarks.detect_candidates
    monkeypatch.setattr(
        landmarks, "detect_candidates", lambda *a, **k: calls.append(1) or real(*a, **k)
    )
    second = json.loads(landmarks.run(video / "frames", out).read_text())
    assert len(calls) == 12 - 5  # only the frames not in the cache
    assert second["frames"] == first["frames"]


def test_missed_frames_between_detections_are_tracked(video: Path, tmp_path: Path, monkeypatch):
    """The detector drops a face between two detections: the predictor runs on the
    interpolated box and finds the subject's landmarks there; a longer gap than
    `track_gap` stays empty."""
    first = json.loads(landmarks.run(video / "frames", tmp_path / "a.json").read_text())
    with_face = [r["index"] for r in first["frames"] if r["face"] is not None]
    # three consecutive detected frames inside a run of detections
    runs = [i for i in with_face if {i - 2, i - 1, i + 1, i + 2} <= set(with_face)]
    assert runs, with_face
    miss = {runs[len(runs) // 2]}
    real = landmarks.detect_candidates
    calls = iter(range(1000))

    def detect(*a, **k):
        return [] if next(calls) in miss else real(*a, **k)

    monkeypatch.setattr(landmarks, "detect_candidates", detect)
    every = landmarks.LandmarksConfig(scan_step=1)  # the detector's calls in frame order
    rec = json.loads(landmarks.run(video / "frames", tmp_path / "b.json", every).read_text())
    i = next(iter(miss))
    got = rec["frames"][i]
    assert got["n_faces"] == 0 and got["face"]["tracked"] and got["frontal"]
    truth = synth.load_truth(video / "synth")
    gt = np.array(truth["landmarks"][i]["points"])
    iod = np.linalg.norm(gt[36] - gt[45])
    err = np.linalg.norm(np.array(got["face"]["points"]) - gt, axis=1)[NON_JAWLINE] / iod
    assert np.sqrt(np.mean(err**2)) < 0.08
    det = np.array(first["frames"][i]["face"]["points"])
    assert np.abs(np.array(got["face"]["points"]) - det).max() < 0.1 * iod
    assert got["file"] in rec["frontal"]
    # the same miss with tracking off, and a gap longer than track_gap: no face
    calls = iter(range(1000))
    cfg = landmarks.LandmarksConfig(track_gap=0, scan_step=1)
    rec = json.loads(landmarks.run(video / "frames", tmp_path / "c.json", cfg).read_text())
    assert rec["frames"][i]["face"] is None
    j = runs[len(runs) // 2]
    miss = {j - 1, j, j + 1}
    calls = iter(range(1000))
    cfg = landmarks.LandmarksConfig(track_gap=2, scan_step=1)
    rec = json.loads(landmarks.run(video / "frames", tmp_path / "d.json", cfg).read_text())
    assert all(rec["frames"][k]["face"] is None for k in miss)


def test_weak_detections_get_their_box_redrawn(video: Path, tmp_path: Path, monkeypatch):
    """A weak detection whose box sits too high and too large (as HOG's do in views
    from above) gets the box the video's strong detections teach, and with it the
    subject's landmarks; with `weak_score` 0 it keeps its poor points."""
    first = json.loads(landmarks.run(video / "frames", tmp_path / "a.json").read_text())
    faces = [r for r in first["frames"] if r["face"] and abs(r["face"]["yaw_deg"]) < 15]
    i = faces[len(faces) // 2]["index"]
    truth = synth.load_truth(video / "synth")
    gt = np.array(truth["landmarks"][i]["points"])
    iod = np.linalg.norm(gt[36] - gt[45])

    def rms(points) -> float:
        e = np.linalg.norm(np.array(points) - gt, axis=1)[NON_JAWLINE] / iod
        return float(np.sqrt(np.mean(e**2)))

    real = landmarks.detect_candidates
    calls = iter(range(1000))

    def detect(rgb, cfg, detector, predictor):
        cands = real(rgb, cfg, detector, predictor)
        if next(calls) != i or not cands:
            return cands
        b = np.array(cands[0]["box"], float)
        size = b[2] - b[0]
        bad = [int(b[0] - 0.2 * size), int(b[1] - 0.5 * size), int(b[2] + 0.2 * size), int(b[3])]
        pts = landmarks.predict_in_box(rgb, bad, predictor)
        return [{"box": bad, "score": 0.05, "points": np.round(pts, 2).tolist()}]

    monkeypatch.setattr(landmarks, "detect_candidates", detect)
    every = landmarks.LandmarksConfig(scan_step=1)  # the detector's calls in frame order
    rec = json.loads(landmarks.run(video / "frames", tmp_path / "b.json", every).read_text())
    got = rec["frames"][i]["face"]
    assert got["refined"] and got["score"] == 0.05
    assert rms(got["points"]) < 0.06
    calls = iter(range(1000))
    cfg = landmarks.LandmarksConfig(weak_score=0.0, scan_step=1)
    rec = json.loads(landmarks.run(video / "frames", tmp_path / "c.json", cfg).read_text())
    kept = rec["frames"][i]["face"]
    print(f"weak box: {rms(kept['points']):.3f} IOD, redrawn: {rms(got['points']):.3f}")
    assert "refined" not in kept
    assert rms(kept["points"]) > rms(got["points"]) + 0.02  # the redrawn box mattered


def test_scan_skips_frames_far_from_any_face(video: Path, tmp_path: Path, monkeypatch):
    """A video whose second half shows no face (the back of an orbit): the scan reads
    every 4th frame there and nothing between, and the faces it keeps are those of a
    run that reads every frame."""
    folder = tmp_path / "frames"
    folder.mkdir()
    shot = sorted((video / "frames").glob("*.jpg"))
    for k, f in enumerate(shot):  # 12 frames with the face, then 12 of an empty room
        (folder / f"{k:04d}.jpg").write_bytes(f.read_bytes())
    room = np.full_like(cv2.imread(str(shot[0])), 90)
    for k in range(12, 24):
        cv2.imwrite(str(folder / f"{k:04d}.jpg"), room)
    every = json.loads(
        landmarks.run(
            folder, tmp_path / "a.json", landmarks.LandmarksConfig(scan_step=1)
        ).read_text()
    )
    calls = []
    real = landmarks.detect_candidates
    monkeypatch.setattr(
        landmarks, "detect_candidates", lambda *a, **k: calls.append(1) or real(*a, **k)
    )
    scan = json.loads(landmarks.run(folder, tmp_path / "b.json").read_text())  # step 4
    unread = [r["index"] for r in scan["frames"] if not r["detected"]]
    assert unread == [13, 14, 15, 17, 18, 19, 21, 22]
    assert len(calls) == 24 - len(unread)
    assert [r["face"] for r in scan["frames"]] == [r["face"] for r in every["frames"]]
    assert scan["frontal"] == every["frontal"]


def test_scan_order_and_neighbours():
    assert landmarks.scan_order(10, 4) == [0, 4, 8, 9]
    assert landmarks.scan_order(9, 4) == [0, 4, 8]
    assert landmarks.scan_order(5, 1) == [0, 1, 2, 3, 4]
    face = [False] * 10
    face[4] = True
    assert landmarks.scan_neighbours(face, [0, 4, 8, 9], 4) == [1, 2, 3, 5, 6, 7]
    face[4], face[9] = False, True
    assert landmarks.scan_neighbours(face, [0, 4, 8, 9], 4) == [6, 7]


def test_gap_boxes_interpolate_only_between_detections():
    def face(x):
        return [{"box": [x, 100, x + 200, 300], "score": 1.0, "points": []}]

    cands = [face(0), [], [], face(30), [], [], [], [], face(100), []]
    choice = [0, None, None, 0, None, None, None, None, 0, None]
    boxes = landmarks.gap_boxes(cands, choice, 3)
    assert boxes == {1: [10, 100, 210, 300], 2: [20, 100, 220, 300]}  # not 4-7, not 9


def test_heatmap_decoding_is_sub_pixel():
    h, w = 32, 40
    yy, xx = np.mgrid[0:h, 0:w] + 0.5  # pixel centres
    truth = np.array([[7.3, 9.8], [20.55, 4.1], [33.9, 27.2]])
    maps = np.stack([np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * 1.5**2)) for x, y in truth])
    assert np.abs(landmarks.decode_heatmaps(maps) - truth).max() < 0.08


def _tiny_fan(path: Path, size: int, peaks_hm: np.ndarray, hm: int) -> None:
    """An ONNX model whose output is fixed heatmaps (Gaussians at `peaks_hm`) plus
    0 * mean(input), so it runs on any (1, 3, size, size) input."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    yy, xx = np.mgrid[0:hm, 0:hm] + 0.5
    maps = np.stack([np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * 1.2**2)) for x, y in peaks_hm])
    const = numpy_helper.from_array(maps[None].astype(np.float32), "maps")
    zero = numpy_helper.from_array(np.zeros((1,), np.float32), "zero")
    nodes = [
        helper.make_node("ReduceMean", ["input"], ["m"], keepdims=1),
        helper.make_node("Mul", ["m", "zero"], ["z"]),
        helper.make_node("Add", ["maps", "z"], ["heatmaps"]),
    ]
    graph = helper.make_graph(
        nodes,
        "tiny_fan",
        [helper.make_tensor_value_info("input", TensorProto.FLOAT, [1, 3, size, size])],
        [helper.make_tensor_value_info("heatmaps", TensorProto.FLOAT, [1, 68, hm, hm])],
        initializer=[const, zero],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, str(path))


def test_onnx_backend_maps_heatmaps_through_the_crop(video: Path, tmp_path: Path):
    rng = np.random.default_rng(3)
    hm = 64
    peaks = rng.uniform(8, 56, (68, 2))
    onnx_path = tmp_path / "fan.onnx"
    _tiny_fan(onnx_path, 128, peaks, hm)
    cfg = landmarks.LandmarksConfig(
        backend="onnx",
        onnx_model=str(onnx_path),
        onnx_input_size=128,
        onnx_crop_scale=1.3,
        max_pnp_error=10.0,
    )
    rec = json.loads(landmarks.run(video / "frames", tmp_path / "l.json", cfg).read_text())
    faces = [r["face"] for r in rec["frames"] if r["face"] is not None]
    assert faces
    for face in faces:
        x0, y0, side = landmarks.crop_square(face["box"], 1.3)
        expected = np.c_[x0 + peaks[:, 0] * side / hm, y0 + peaks[:, 1] * side / hm]
        assert np.abs(np.array(face["points"]) - expected).max() < 0.05 * side / hm + 0.01


def test_onnx_model_must_exist(tmp_path: Path):
    from headfit.core.errors import ConfigError

    with pytest.raises(ConfigError, match="onnx_model"):
        landmarks.LandmarksConfig(backend="onnx", onnx_model=str(tmp_path / "none.onnx"))
