"""Stage `landmarks`: the subject's face and 68 iBUG points in every frame.

Detection runs on frames shrunk to `detect_max_side`; the 68-point predictor runs
on the full-resolution frame. Every frame's candidates (all faces found) are
cached as they are computed (`landmarks_cache.jsonl` beside the output), so a
killed run resumes where it stopped. The subject's face is then chosen in every
frame at once: a dynamic programme over frames prefers large, confident faces and
penalises jumps in position and size between consecutive chosen faces, so a second
face (a person in the background, a poster) is not taken.

Frontal frames, as in the paper, are the frames where the face is detected (about
the frontal half of the head, profiles included when detected), kept only where the
68 points fit the open model's mean landmarks under a perspective camera (PnP) with
a small reprojection error: a detector false positive on the back of the head does
not fit a face. The PnP pose also gives an approximate yaw. The frontal frames are
split deterministically into a fit half and a withheld half (alternating in frame
order), as the paper fits on one half and measures landmark error on the other.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from headfit.core import atomic
from headfit.core.errors import ConfigError, HeadfitError, InputError
from headfit.core.log import Progress, get_logger

log = get_logger()
SCHEMA_VERSION = 1


@dataclass(frozen=True)
class LandmarksConfig:
    # "hog" (dlib's frontal HOG), "cnn" (dlib's MMOD CNN) or "auto": the CNN on photo
    # sets, HOG on videos. On Livia the CNN finds the subject's face in 16 and 13 of
    # the passes' photos, HOG in 6 and 5; at 2.5 s a photo (480 px) against 1.1 s, too
    # slow for a 250-frame video, whose neighbouring frames make up for HOG's misses.
    detector: str = "auto"
    detect_max_side: int = 960  # HOG detection on frames shrunk to this longest side
    cnn_max_side: int = 480  # CNN detection on frames shrunk to this longest side
    upsample: int = 0  # dlib detector upsampling on the shrunk frame
    min_frontal: int = 6  # fewer frontal frames than this is an error (videos)
    # A photo set of a few dozen shots all around a head has few frontal photos
    min_frontal_photos: int = 3
    max_pnp_error: float = 0.12  # PnP reprojection RMS / inter-ocular distance
    jump_weight: float = 2.0  # subject tracking: cost per face-size of centre jump
    # Frames the detector misses between two of the subject's detections at most
    # this many frames apart get the predictor on the interpolated box (0: off).
    track_gap: int = 3
    # Videos: the detector first runs on every `scan_step`-th frame, then on every
    # frame within `scan_step` of one where it found a face; frames between two scanned
    # frames without a face (the back and top of the orbit) are never read. 1: every
    # frame. Photo sets are always detected in every photo.
    scan_step: int = 4
    # A detection scored below `weak_score`, of a face within `refine_max_yaw` degrees
    # of frontal, gets its box redrawn twice around its own points (as the detector
    # draws boxes on this video's strong detections) and the predictor run again:
    # weak HOG boxes, in views from above, sit too high or too large on the face.
    weak_score: float = 0.35
    refine_max_yaw: float = 25.0
    # Landmark backend: dlib's 68-point predictor, or a user-supplied FAN-style ONNX
    # model (input (1, 3, S, S) RGB, output (1, 68, h, w) heatmaps).
    backend: str = "dlib"
    onnx_model: str = ""
    onnx_input_size: int = 256
    onnx_mean: tuple[float, float, float] = (0.0, 0.0, 0.0)  # on RGB scaled to [0, 1]
    onnx_std: tuple[float, float, float] = (1.0, 1.0, 1.0)
    onnx_crop_scale: float = 1.25  # square crop: this times the detector box's longer side

    def __post_init__(self) -> None:
        if self.detector not in ("auto", "hog", "cnn"):
            raise ConfigError(
                f"landmarks.detector must be 'auto', 'hog' or 'cnn', got {self.detector!r}"
            )
        if self.cnn_max_side < 64:
            raise ConfigError("landmarks.cnn_max_side must be at least 64")
        if self.backend not in ("dlib", "onnx"):
            raise ConfigError(f"landmarks.backend must be 'dlib' or 'onnx', got {self.backend!r}")
        if self.backend == "onnx" and not Path(self.onnx_model).is_file():
            raise ConfigError(f"landmarks.onnx_model {self.onnx_model!r} is not a file")
        if self.detect_max_side < 64:
            raise ConfigError("landmarks.detect_max_side must be at least 64")
        if self.min_frontal < 1 or self.min_frontal_photos < 1:
            raise ConfigError("landmarks.min_frontal and min_frontal_photos must be at least 1")
        if not 0 <= self.track_gap <= 30:
            raise ConfigError("landmarks.track_gap must be in [0, 30]")
        if not 1 <= self.scan_step <= 30:
            raise ConfigError("landmarks.scan_step must be in [1, 30]")


def _detector(kind: str):
    import dlib

    from headfit.core.dlib_face import model_file

    if kind == "hog":
        det = dlib.get_frontal_face_detector()
        return lambda img, up: list(zip(*det.run(img, up, 0.0)[:2], strict=True))
    cnn = dlib.cnn_face_detection_model_v1(str(model_file("mmod_human_face_detector.dat")))
    return lambda img, up: [(d.rect, float(d.confidence)) for d in cnn(img, up)]


def decode_heatmaps(heatmaps: np.ndarray) -> np.ndarray:
    """Sub-pixel peaks (K, 2) of heatmaps (K, h, w), in heatmap pixels with pixel
    centres at +0.5: the arg-max refined by the vertex of a parabola through it and
    its two neighbours, on each axis."""
    k, h, w = heatmaps.shape
    flat = heatmaps.reshape(k, -1).argmax(axis=1)
    py, px = np.divmod(flat, w)
    out = np.zeros((k, 2))
    for i in range(k):
        hm, y, x = heatmaps[i], py[i], px[i]
        dx = dy = 0.0
        if 0 < x < w - 1:
            a, b, c = hm[y, x - 1], hm[y, x], hm[y, x + 1]
            den = a - 2 * b + c
            dx = float(np.clip(0.5 * (a - c) / den, -0.5, 0.5)) if den < 0 else 0.0
        if 0 < y < h - 1:
            a, b, c = hm[y - 1, x], hm[y, x], hm[y + 1, x]
            den = a - 2 * b + c
            dy = float(np.clip(0.5 * (a - c) / den, -0.5, 0.5)) if den < 0 else 0.0
        out[i] = (x + 0.5 + dx, y + 0.5 + dy)
    return out


def crop_square(box: list[int], scale: float) -> tuple[float, float, float]:
    """(x0, y0, side) of the square crop centred on a detector box (full-frame px)."""
    cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
    side = scale * max(box[2] - box[0], box[3] - box[1])
    return cx - side / 2, cy - side / 2, side


class OnnxLandmarks:
    """68 landmarks from a FAN-style heatmap model run with onnxruntime."""

    def __init__(self, cfg: LandmarksConfig):
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(
                cfg.onnx_model, opts, providers=["CPUExecutionProvider"]
            )
        except Exception as exc:  # onnxruntime raises its own exception types
            raise InputError(cfg.onnx_model, f"not a loadable ONNX model ({exc})") from exc
        self.input = self.session.get_inputs()[0].name
        self.cfg = cfg

    def __call__(self, rgb: np.ndarray, box: list[int]) -> np.ndarray:
        S = self.cfg.onnx_input_size
        x0, y0, side = crop_square(box, self.cfg.onnx_crop_scale)
        # crop pixel u (OpenCV index) has its centre at frame point x0 + (u + 0.5) * side / S
        a = side / S
        M = np.array([[a, 0, x0 + 0.5 * a - 0.5], [0, a, y0 + 0.5 * a - 0.5]])
        crop = cv2.warpAffine(
            rgb,
            M,
            (S, S),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_CONSTANT,
        )
        mean = np.array(self.cfg.onnx_mean, np.float32)
        std = np.array(self.cfg.onnx_std, np.float32)
        x = (crop.astype(np.float32) / 255.0 - mean) / std
        heat = self.session.run(None, {self.input: x.transpose(2, 0, 1)[None]})[0]
        if heat.ndim != 4 or heat.shape[1] != 68:
            raise InputError(
                self.cfg.onnx_model, f"expected (1, 68, h, w) heatmaps, got {heat.shape}"
            )
        peaks = decode_heatmaps(heat[0])  # heatmap px
        h, w = heat.shape[2:]
        return np.c_[x0 + peaks[:, 0] * side / w, y0 + peaks[:, 1] * side / h]


# The box dlib's HOG detector draws around a face, relative to the bounding box of
# its non-jawline points (left, top, right, bottom offsets from the centre, in units
# of the points' width): the median over the 26 HOG detections of a synthetic
# orbit (seed 1). dlib's 68-point predictor was trained on such boxes.
HOG_BOX_FROM_POINTS = np.array([-0.694, -0.679, 0.678, 0.705])
# dlib's CNN (MMOD) box is smaller and higher than the HOG box of the same face: on
# the same orbit the HOG box is 1.13 times as large, its centre 0.07 of the size
# lower. The predictor on the raw CNN box missed by 12% of the inter-ocular distance
# (faces within 20 degrees of frontal), on the converted and redrawn box by 3.5%,
# as on HOG's own (3.5%).
CNN_TO_HOG_SCALE, CNN_TO_HOG_DY = 1.13, 0.07


def cnn_to_hog_box(box: list[int]) -> list[int]:
    """The HOG-like box (full-frame px) of a face found by the CNN in `box`."""
    b = np.asarray(box, float)
    size = b[2:] - b[:2]
    c = (b[:2] + b[2:]) / 2 + [0.0, CNN_TO_HOG_DY * size[1]]
    half = CNN_TO_HOG_SCALE * size / 2
    return [int(round(v)) for v in np.r_[c - half, c + half]]


def detect_candidates(
    rgb: np.ndarray, cfg: LandmarksConfig, detector, predictor
) -> list[dict[str, Any]]:
    """All faces in one frame: box (full-frame px), score, 68 points (+0.5 pixel
    centre convention). A CNN detection's box is made HOG-like and redrawn twice
    around its own points, as the predictor expects."""
    import dlib

    h, w = rgb.shape[:2]
    side = cfg.cnn_max_side if cfg.detector == "cnn" else cfg.detect_max_side
    s = max(1.0, max(h, w) / side)
    small = (
        rgb
        if s == 1.0
        else cv2.resize(rgb, (round(w / s), round(h / s)), interpolation=cv2.INTER_AREA)
    )
    out = []
    for rect, score in detector(small, cfg.upsample):
        full = dlib.rectangle(
            int(round(rect.left() * s)),
            int(round(rect.top() * s)),
            int(round(rect.right() * s)),
            int(round(rect.bottom() * s)),
        )
        box = [full.left(), full.top(), full.right(), full.bottom()]
        if cfg.detector == "cnn":
            box, pts = redraw_box(
                rgb, predict_in_box(rgb, cnn_to_hog_box(box), predictor), HOG_BOX, predictor
            )
        else:
            pts = predict_in_box(rgb, box, predictor)
        out.append(
            {
                "box": box,
                "score": round(float(score), 4),
                "points": np.round(pts, 2).tolist(),
            }
        )
    return out


def choose_subject(
    candidates: list[list[dict[str, Any]]], jump_weight: float, video: bool = True
) -> list[int | None]:
    """Index of the subject's face in each frame (None: no face). In a video, by
    dynamic programming over frames that have candidates (the subject moves little
    between frames); in a photo set, where nothing ties one photo to the next, the
    largest and most confident face of each photo. Either is checked later against
    the reconstruction (`headfit.subject`)."""
    sizes = [
        np.sqrt((c["box"][2] - c["box"][0]) * (c["box"][3] - c["box"][1]))
        for frame in candidates
        for c in frame
    ]
    if not sizes:
        return [None] * len(candidates)
    big = max(sizes)

    def unary(c: dict[str, Any]) -> float:
        size = np.sqrt((c["box"][2] - c["box"][0]) * (c["box"][3] - c["box"][1]))
        return -np.log(size / big) * 3.0 - 0.5 * c["score"]

    def centre(c):
        b = c["box"]
        return np.array([(b[0] + b[2]) / 2, (b[1] + b[3]) / 2]), np.sqrt(
            (b[2] - b[0]) * (b[3] - b[1])
        )

    if not video:
        return [int(np.argmin([unary(c) for c in f])) if f else None for f in candidates]
    frames = [i for i, f in enumerate(candidates) if f]
    cost: list[np.ndarray] = []
    back: list[np.ndarray] = []
    for k, i in enumerate(frames):
        u = np.array([unary(c) for c in candidates[i]])
        if k == 0:
            cost.append(u)
            back.append(np.zeros(len(u), dtype=int))
            continue
        prev = candidates[frames[k - 1]]
        gap = i - frames[k - 1]
        pair = np.zeros((len(prev), len(candidates[i])))
        for a, pa in enumerate(prev):
            ca, sa = centre(pa)
            for b, pb in enumerate(candidates[i]):
                cb, sb = centre(pb)
                pair[a, b] = (
                    jump_weight
                    * (np.linalg.norm(ca - cb) / max(sa, sb) + abs(np.log(sa / sb)))
                    / np.sqrt(gap)
                )
        total = cost[-1][:, None] + pair
        back.append(total.argmin(axis=0))
        cost.append(total.min(axis=0) + u)
    choice: list[int | None] = [None] * len(candidates)
    j = int(np.argmin(cost[-1]))
    for k in range(len(frames) - 1, -1, -1):
        choice[frames[k]] = j
        j = int(back[k][j])
    return choice


def gap_boxes(
    candidates: list[list[dict[str, Any]]], choice: list[int | None], max_gap: int
) -> dict[int, list[int]]:
    """Boxes (full-frame px) for the frames without a face that lie between two
    frames with the subject's face at most `max_gap` + 1 frames apart: the HOG
    detector drops faces at some yaw and pitch combinations while the face is in
    view, and the camera moves smoothly, so the box is interpolated linearly."""
    have = [i for i, j in enumerate(choice) if j is not None]
    out: dict[int, list[int]] = {}
    for a, b in zip(have, have[1:], strict=False):
        if not 1 < b - a <= max_gap + 1:
            continue
        ba = np.array(candidates[a][choice[a]]["box"], float)
        bb = np.array(candidates[b][choice[b]]["box"], float)
        for i in range(a + 1, b):
            t = (i - a) / (b - a)
            out[i] = [int(round(v)) for v in (1 - t) * ba + t * bb]
    return out


def _points_frame(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Centre and width (px) of the non-jawline points' bounding box."""
    p = np.asarray(points, float)[17:]
    lo, hi = p.min(0), p.max(0)
    return (lo + hi) / 2, max(hi[0] - lo[0], 1.0)


def box_model(rel: np.ndarray):
    """A function from 68 points to a box: offsets `rel` (4,) from the centre of the
    points' non-jawline bounding box, in units of its width."""

    def to_box(points: np.ndarray) -> list[int]:
        c, size = _points_frame(points)
        return [int(round(v)) for v in np.r_[c + rel[:2] * size, c + rel[2:] * size]]

    return to_box


HOG_BOX = box_model(HOG_BOX_FROM_POINTS)


def box_from_points(faces: list[dict[str, Any]]):
    """A function from 68 points to the box the detector draws around such a face,
    learnt from this video's detections (median offset and scale of the box
    relative to the points' non-jawline bounding box)."""
    rel = []
    for f in faces:
        c, size = _points_frame(f["points"])
        b = np.asarray(f["box"], float)
        rel.append(np.r_[(b[:2] - c) / size, (b[2:] - c) / size])
    return box_model(np.median(np.array(rel), axis=0))


def redraw_box(rgb: np.ndarray, pts: np.ndarray, to_box, predictor):
    """Twice: the box the detector would have drawn around these points, and the
    predictor's points in it. Returns (box, points)."""
    for _ in range(2):
        box = to_box(pts)
        pts = predict_in_box(rgb, box, predictor)
    return box, pts


def predict_in_box(rgb: np.ndarray, box: list[int], predictor) -> np.ndarray:
    """The 68 points (+0.5 pixel-centre convention) of the face in `box`."""
    import dlib

    if isinstance(predictor, OnnxLandmarks):
        return predictor(rgb, box)
    shape = predictor(rgb, dlib.rectangle(*box))
    return np.array([[p.x, p.y] for p in shape.parts()], dtype=np.float64) + 0.5


def pnp_yaw(
    points: np.ndarray, model_lm: np.ndarray, width: int, height: int
) -> tuple[float, float]:
    """Yaw (degrees, 0 = frontal, positive = the subject turned to their left) and the
    RMS reprojection error / inter-ocular distance of a 68-point fit of the model's
    mean landmarks (non-jawline), with a phone-like focal length."""
    f = float(max(width, height))
    K = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])
    idx = np.arange(17, 68)
    obj = model_lm[idx].astype(np.float64)
    img = points[idx].astype(np.float64)
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, None, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        return float("nan"), float("inf")
    proj, _ = cv2.projectPoints(obj, rvec, tvec, K, None)
    iod = np.linalg.norm(points[36] - points[45]) + 1e-9
    rms = float(np.sqrt(np.mean(np.sum((proj[:, 0] - img) ** 2, axis=1))) / iod)
    R, _ = cv2.Rodrigues(rvec)
    # model +z (out of the face) seen in camera coordinates; camera looks along +z
    fwd = R @ np.array([0.0, 0.0, 1.0])
    yaw = float(np.degrees(np.arctan2(-fwd[0], -fwd[2])))
    return yaw, rms


def scan_order(n: int, step: int) -> list[int]:
    """The frames the detector reads first: every `step`-th and the last."""
    first = list(range(0, n, step))
    if n and first[-1] != n - 1:
        first.append(n - 1)
    return first


def scan_neighbours(has_face: list[bool], scanned: list[int], step: int) -> list[int]:
    """Frames not yet read that lie within `step` of a scanned frame with a face: the
    run of faces around it is then read in full up to the next scanned frame on
    either side."""
    done = set(scanned)
    out = set()
    for i in scanned:
        if has_face[i]:
            out.update(j for j in range(i - step + 1, i + step) if 0 <= j < len(has_face))
    return sorted(out - done)


def run(
    frames_dir: Path | str,
    out_path: Path | str,
    cfg: LandmarksConfig | None = None,
    video: str = "",
) -> Path:
    """Detect the subject's landmarks in every frame of `frames_dir`; write `out_path`
    (landmarks.json)."""
    from headfit.core.dlib_face import shape_predictor
    from headfit.models.model import load_model

    cfg = cfg or LandmarksConfig()
    frames_dir, out_path = Path(frames_dir), Path(out_path)
    name = video or str(frames_dir)
    atomic.remove(out_path)
    files = sorted(frames_dir.glob("*.jpg"))
    if not files:
        raise InputError(frames_dir, "no frames (*.jpg)")
    t0 = time.perf_counter()
    meta_path = frames_dir.parent / "frames.json"
    source_type = atomic.read_json(meta_path).get("source_type") if meta_path.is_file() else None
    video = source_type != "images"
    min_frontal = cfg.min_frontal if video else cfg.min_frontal_photos
    if cfg.detector == "auto":
        cfg = dataclasses.replace(cfg, detector="hog" if video else "cnn")
    cache_path = out_path.with_name(out_path.stem + "_cache.jsonl")
    cache = _read_cache(cache_path, cfg)
    if cache:
        log.info("landmarks: %d frames' detections from an earlier run", len(cache))
    detector = _detector(cfg.detector)
    predictor = OnnxLandmarks(cfg) if cfg.backend == "onnx" else shape_predictor()
    candidates: list[list[dict[str, Any]]] = [[] for _ in files]
    sizes: list[tuple[int, int] | None] = [None] * len(files)
    step = cfg.scan_step if video else 1
    with cache_path.open("a") as fh:
        if cache_path.stat().st_size == 0:
            fh.write(json.dumps({"config": _cache_key(cfg)}) + "\n")

        def detect(i: int, progress: Progress) -> None:
            f = files[i]
            progress.step()
            img = cv2.imread(str(f), cv2.IMREAD_COLOR)
            if img is None:
                raise InputError(f, "not a readable frame")
            sizes[i] = (img.shape[1], img.shape[0])
            key = f"{f.name}:{f.stat().st_size}"
            if key in cache:
                candidates[i] = cache[key]
                return
            candidates[i] = detect_candidates(
                cv2.cvtColor(img, cv2.COLOR_BGR2RGB), cfg, detector, predictor
            )
            fh.write(json.dumps({"key": key, "candidates": candidates[i]}) + "\n")
            fh.flush()

        scanned = scan_order(len(files), step)
        progress = Progress("landmarks: frames" if step == 1 else "landmarks: scan", len(scanned))
        for i in scanned:
            detect(i, progress)
        near = scan_neighbours([bool(c) for c in candidates], scanned, step)
        progress = Progress("landmarks: frames near faces", len(near))
        for i in near:
            detect(i, progress)
    read = [s is not None for s in sizes]
    choice = choose_subject(candidates, cfg.jump_weight, video)
    model_lm = load_model("open").landmarks()
    tracked = {}
    # Photos are metres of camera travel apart: a box between two of them is invented
    gaps = gap_boxes(candidates, choice, cfg.track_gap) if video else {}
    chosen = [candidates[i][j] for i, j in enumerate(choice) if j is not None]
    strong = [c for c in chosen if c["score"] is not None and c["score"] >= cfg.weak_score]
    # the boxes of strong detections teach where the detector puts a box
    to_box = box_from_points(strong if len(strong) >= 5 else chosen) if chosen else None

    def redraw(rgb: np.ndarray, pts: np.ndarray) -> tuple[list[int], np.ndarray]:
        return redraw_box(rgb, pts, to_box, predictor)

    for i, box in gaps.items():
        rgb = cv2.cvtColor(cv2.imread(str(files[i]), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        sizes[i] = (rgb.shape[1], rgb.shape[0])
        box, pts = redraw(rgb, predict_in_box(rgb, box, predictor))
        tracked[i] = {"box": box, "score": None, "points": np.round(pts, 2).tolist()}
    refined = {}
    if len(strong) >= 5 and cfg.detector == "hog":  # CNN boxes are redrawn already
        for i, j in enumerate(choice):
            c = candidates[i][j] if j is not None else None
            if c is None or c["score"] is None or c["score"] >= cfg.weak_score:
                continue
            yaw, _ = pnp_yaw(np.array(c["points"]), model_lm, *sizes[i])
            if not abs(yaw) <= cfg.refine_max_yaw:
                continue
            rgb = cv2.cvtColor(cv2.imread(str(files[i]), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
            box, pts = redraw(rgb, np.array(c["points"]))
            refined[i] = {**c, "box": box, "points": np.round(pts, 2).tolist(), "refined": True}
    records, frontal = [], []
    for i, (f, cands, j) in enumerate(zip(files, candidates, choice, strict=True)):
        rec: dict[str, Any] = {
            "file": f.name,
            "index": i,
            "n_faces": len(cands),
            "detected": read[i],  # False: skipped by the scan, no face near it
            "face": None,
            "frontal": False,
            # every face found, for the check against the reconstruction
            "candidates": [_with_pose(c, model_lm, sizes[i], cfg) for c in cands],
        }
        if i in refined:
            rec["candidates"][j] = _with_pose(refined[i], model_lm, sizes[i], cfg)
        # the chosen candidate carries its pose already; a tracked face gets one here
        if j is not None:
            face = dict(rec["candidates"][j])
        elif i in tracked:
            face = _with_pose(tracked[i], model_lm, sizes[i], cfg)
            if not face["frontal"]:
                face = None  # a tracked box must hold a face as well as a detection does
        else:
            face = None
        if face is not None:
            face["tracked"] = j is None
            rec["face"] = face
            rec["frontal"] = face["frontal"]
            if j is None:
                rec["candidates"].append(dict(face))
            if rec["frontal"]:
                frontal.append(f.name)
        records.append(rec)
    with_face = sum(r["face"] is not None for r in records)
    if with_face == 0:
        raise HeadfitError(f"{name}: no face found in any of {len(files)} frames")
    if len(frontal) < min_frontal:
        key = "min_frontal" if video else "min_frontal_photos"
        raise HeadfitError(
            f"{name}: only {len(frontal)} frontal frames (faces in {with_face} of {len(files)}), "
            f"fewer than landmarks.{key}={min_frontal}"
        )

    fit, withheld = split_fit_withheld(frontal)
    atomic.write_json(
        out_path,
        {
            "schema_version": SCHEMA_VERSION,
            "source_type": source_type,
            "frames": records,
            "frontal": frontal,
            "fit": fit,
            "withheld": withheld,
            "config": dataclasses.asdict(cfg),
            "convention": "frame pixels; top-left pixel centre at (0.5, 0.5); iBUG 68",
        },
    )
    log.info(
        "%s: faces in %d of %d frames (%d read), %d frontal (%d fit, %d withheld) in %.1f s",
        name,
        with_face,
        len(files),
        sum(read),
        len(frontal),
        len(fit),
        len(withheld),
        time.perf_counter() - t0,
    )
    return out_path


def _with_pose(
    c: dict[str, Any], model_lm: np.ndarray, size: tuple[int, int], cfg: LandmarksConfig
) -> dict[str, Any]:
    """A candidate face with its PnP yaw and error, and whether it fits a face."""
    yaw, err = pnp_yaw(np.array(c["points"]), model_lm, *size)
    return {
        **c,
        "yaw_deg": round(yaw, 2) if np.isfinite(yaw) else None,
        "pnp_error": round(err, 4) if np.isfinite(err) else None,
        "frontal": bool(np.isfinite(err) and err <= cfg.max_pnp_error),
    }


def _cache_key(cfg: LandmarksConfig) -> dict[str, Any]:
    """The settings that change detections (JSON-normalised)."""
    key = dataclasses.asdict(cfg)
    for later in (
        "min_frontal",
        "min_frontal_photos",
        "max_pnp_error",
        "jump_weight",
        "track_gap",
        "scan_step",
        "weak_score",
        "refine_max_yaw",
    ):
        key.pop(later)  # used after detection: changing them keeps the cache
    return json.loads(json.dumps(key))


def _read_cache(path: Path, cfg: LandmarksConfig) -> dict[str, list[dict[str, Any]]]:
    """Detections of an earlier (possibly killed) run with the same settings."""
    if not path.is_file():
        return {}
    out: dict[str, list[dict[str, Any]]] = {}
    lines = path.read_text().splitlines()
    try:
        head = json.loads(lines[0]) if lines else {}
    except ValueError:
        head = {}
    if head.get("config") != _cache_key(cfg):
        path.unlink()  # other settings: start again
        return {}
    good = [lines[0]]
    for line in lines[1:]:
        try:
            rec = json.loads(line)
        except ValueError:
            break  # a line cut by a kill ends the usable part
        out[rec["key"]] = rec["candidates"]
        good.append(line)
    if len(good) < len(lines):
        path.write_text("\n".join(good) + "\n")
    return out


def load(path: Path | str) -> dict[str, Any]:
    return atomic.read_json(path)


def split_fit_withheld(frontal: list[str]) -> tuple[list[str], list[str]]:
    """Alternate frontal frames into a fit half and a withheld half (the paper fits
    on one and measures on the other); at least two are always fitted."""
    if len(frontal) <= 2:
        return list(frontal), []
    return frontal[0::2], frontal[1::2]
