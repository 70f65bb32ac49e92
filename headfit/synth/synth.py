"""`headfit synth`: a ground-truth video of a still head filmed by a moving camera.

The parts are the modules beside this one: `config`, `subject` (the head and its
skin), `world` (torso and room), `camera_path` and `renderer`; this one renders
the frames and writes the truth.

A subject is a head drawn from a morphable model (default: the open model) by seed,
optionally pushed out of the model's span by a smooth random displacement and a mild
asymmetry; a neck, shoulders and upper torso are attached; the scene is a textured
room with a few objects. A handheld-looking orbit (full or partial azimuth,
elevation varying, distance 0.4-0.7 m, small roll and jitter) films it with
phone-like intrinsics. Frames are ray cast with Open3D (edge pixels supersampled),
shaded Lambert plus ambient under a key light, and encoded to H.264 MP4.

World frame = model space of the subject (mm, y up, +z out of the face), so the
true mesh, cameras and landmarks are all in mm. Cameras follow COLMAP's convention
(`cam_from_world`, x right, y down, z forward; pixel centres at +0.5).

Output folder:

- `video.mp4`
- `truth/mesh.ply`: the true head surface (world, mm), the model's topology
- `truth/truth.json`: subject (alpha, deformation), intrinsics, every frame's
  `cam_from_world`, 68 landmarks in 2D with visibility, head measures and ratios
- `truth/annotations.json`: the anthropometric annotation a clinician would make
  (see `headfit.annotations`), filled in from the truth
- `truth/lidar.db3` (with `lidar=True`): a RealSense depth + colour recording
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
from headfit.core.cameras import Camera
from headfit.core.log import get_logger
from headfit.core.render import Scene, look_at
from headfit.models.model import load_model
from headfit.synth.camera_path import trajectory
from headfit.synth.config import SynthConfig
from headfit.synth.renderer import Renderer
from headfit.synth.subject import (
    LESION_RGB,
    Subject,
    make_subject,
    scalp_weight,
)
from headfit.synth.sway import in_head_frame, motion_figures, sitter_poses
from headfit.synth.world import World, build_world

log = get_logger()
SCHEMA_VERSION = 1


# -- ground truth -----------------------------------------------------------------------
def landmark_truth(subject: Subject, cams: list[Camera], scene: Scene) -> list[dict[str, Any]]:
    lm = subject.model.landmarks(subject.vertices)
    out = []
    for cam in cams:
        uv, z = cam.project(lm)
        inside = (
            (z > 0)
            & (uv[:, 0] >= 0)
            & (uv[:, 0] < cam.width)
            & (uv[:, 1] >= 0)
            & (uv[:, 1] < cam.height)
        )
        vis = inside & scene.visible(lm, cam, tol=1.5)
        out.append({"points": np.round(uv, 3).tolist(), "visible": vis.tolist()})
    return out


def head_angles(cams: list[Camera], subject: Subject) -> tuple[np.ndarray, np.ndarray]:
    """Yaw (azimuth) and elevation in degrees of each camera around the head, in
    model space (yaw 0: in front of the face, positive towards the subject's left)."""
    c = np.array([cam.centre for cam in cams])
    centre = subject.vertices[~subject.model.regions["neck"]].mean(0)
    d = c - centre
    yaw = np.degrees(np.arctan2(d[:, 0], d[:, 2]))
    el = np.degrees(np.arctan2(d[:, 1], np.hypot(d[:, 0], d[:, 2])))
    return yaw, el


def _encode(frames_iter, path: Path, cfg: SynthConfig) -> None:
    import imageio_ffmpeg

    writer = imageio_ffmpeg.write_frames(
        str(path),
        (cfg.width, cfg.height),
        fps=cfg.fps,
        codec="libx264",
        quality=None,
        macro_block_size=1,
        pix_fmt_in="rgb24",
        pix_fmt_out="yuv420p",
        output_params=["-crf", str(cfg.crf), "-preset", "ultrafast", "-threads", "2"],
        ffmpeg_log_level="error",
    )
    writer.send(None)
    for frame in frames_iter:
        writer.send(np.ascontiguousarray(frame))
    writer.close()


def _stage(cfg: SynthConfig):
    """The subject, its room, the renderer and the camera path of a capture (world =
    model space, mm), and the session's generator where the exposure is drawn next."""
    model = load_model(cfg.model)
    subject = make_subject(cfg, model)
    world = build_world(subject, np.random.default_rng([cfg.seed, 31337]), cfg.workers)
    srng = np.random.default_rng([cfg.seed, cfg.session, 15485863])
    f = 0.5 * cfg.width / np.tan(np.radians(cfg.hfov_deg) / 2)
    K = np.array([[f, 0, cfg.width / 2], [0, f, cfg.height / 2], [0, 0, 1.0]])
    centre = subject.vertices[~model.regions["neck"]].mean(0)
    cams = trajectory(cfg, centre, K)
    # Key light from above-front-left or -right, per session.
    az = srng.uniform(-70, 70)
    el = srng.uniform(25, 55)
    light_from = np.array(
        [
            np.sin(np.radians(az)) * np.cos(np.radians(el)),
            np.sin(np.radians(el)),
            np.cos(np.radians(az)) * np.cos(np.radians(el)),
        ]
    )
    renderer = Renderer(
        world,
        subject,
        cfg.width,
        cfg.height,
        K,
        -light_from,
        ambient=float(srng.uniform(0.35, 0.5)),
    )
    return model, subject, world, renderer, cams, centre, srng


def region_contrast(cfg: SynthConfig, sigma_mm: float = 2.0) -> dict[str, float]:
    """Fine-scale contrast (`local_contrast`, blur of `sigma_mm` on the surface) of the
    face's skin and of the scalp above the ears, each seen square-on from 550 mm in
    the capture's light: a front view for the face (its painted features left out),
    a view from 60 degrees above the back for the scalp."""
    from headfit.core.images import local_contrast

    model, subject, world, renderer, cams, centre, _ = _stage(cfg)
    K = renderer.K
    region = scalp_weight(model, subject.vertices)
    out: dict[str, float] = {}
    for name, (az, el) in {"face": (0.0, 5.0), "scalp": (180.0, 60.0)}.items():
        a, e = np.radians(az), np.radians(el)
        eye = centre + 550.0 * np.array([np.sin(a) * np.cos(e), np.sin(e), np.cos(a) * np.cos(e)])
        R, t = look_at(eye, centre)
        cam = Camera.pinhole(K, cfg.width, cfg.height, R, t)
        img, head = renderer.render(cam)
        d = renderer.d_cam @ R.astype(np.float32)
        rays = np.concatenate([np.broadcast_to(eye.astype(np.float32), d.shape), d], 1)
        hit = world.scene.cast(rays)
        on = hit["hit"] & (hit["geometry_ids"] == world.head_id) & head.ravel()
        f = model.faces[hit["primitive_ids"][on].astype(np.int64)]
        uv = hit["primitive_uvs"][on]
        w = np.einsum("ik,ik->i", np.c_[1 - uv.sum(1), uv], region[f])
        p = eye + d[on] * hit["t_hit"][on, None]
        square = np.abs(np.einsum("ij,ij->i", hit["primitive_normals"][on], d[on])) > 0.7
        if name == "face":
            ij = ((p[:, :2] - subject.mask_origin) / subject.mask_mm_per_px).astype(np.int64)
            hgt, wid = subject.feature_mask.shape
            ij[:, 0] = np.clip(ij[:, 0], 0, wid - 1)
            ij[:, 1] = np.clip(ij[:, 1], 0, hgt - 1)
            plain = subject.feature_mask[ij[:, 1], ij[:, 0]] == 0
            sel = (w == 0) & model.regions["face"][f].all(1) & plain & square
        else:
            sel = (w > 0.99) & square
        mask = np.zeros(cfg.height * cfg.width, bool)
        mask[np.flatnonzero(on)[sel]] = True
        depth = float(np.median(hit["t_hit"][on][sel])) if sel.any() else 550.0
        sigma_px = sigma_mm * float(K[0, 0]) / depth
        gray = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        out[name] = round(local_contrast(gray, mask.reshape(cfg.height, cfg.width), sigma_px), 4)
    return out


def run(cfg: SynthConfig, out_dir: Path | str) -> Path:
    """Render the video and write the ground truth into `out_dir` (all or nothing)."""
    from headfit.core.meshio import write_ply
    from headfit.models.annotations import annotation_from_truth
    from headfit.models.measures import head_measures

    global _FRAME_JOB
    t0 = time.perf_counter()
    out_dir = Path(out_dir)
    model, subject, world, renderer, cams, centre, srng = _stage(cfg)
    K = renderer.K
    # `cams` film the room; the truth is the head's: where the sitter sways, every
    # camera is given relative to the head (its rest frame, the truth mesh's)
    poses = sitter_poses(cfg, centre)
    head_cams = (
        cams if poses is None else [in_head_frame(c, p) for c, p in zip(cams, poses, strict=True)]
    )
    exposure = 1.0 + cfg.exposure_drift * np.sin(
        np.linspace(0, np.pi, cfg.n_frames) + srng.uniform(0, np.pi)
    )
    gain = float(srng.uniform(0.95, 1.1))

    with atomic.atomic_dir(out_dir) as tmp:
        (tmp / "truth").mkdir()
        _FRAME_JOB = _FrameJob(renderer, cams, head_cams, poses, gain * exposure, cfg, centre)
        import multiprocessing as mp

        # Frames are independent: render them in worker processes (forked, so the
        # scene is shared) and encode in order.
        workers = max(1, min(cfg.workers, cfg.n_frames))
        if workers > 1:
            world.scene.threads = 1  # one core per worker process
            pool = mp.get_context("fork").Pool(workers)
            frames = pool.imap(_render_frame, range(cfg.n_frames), chunksize=2)
        else:
            pool = None
            frames = map(_render_frame, range(cfg.n_frames))
        try:
            _encode(frames, tmp / "video.mp4", cfg)
        finally:
            if pool is not None:
                pool.terminate()
            _FRAME_JOB = None
            world.scene.threads = cfg.workers
        write_ply(tmp / "truth" / "mesh.ply", subject.vertices, model.faces)
        hair = subject.hair_layer
        if hair is not None:
            # the outer surface (model topology: the skin where no hair grows), the
            # thickness per vertex and the scalp's hair/skin mask
            write_ply(tmp / "truth" / "outer.ply", hair.outer, model.faces)
            with open(tmp / "truth" / "hair.npz", "wb") as fh:
                np.savez_compressed(fh, thickness_mm=hair.thickness, covered=hair.covered)
        yaw, elev = head_angles(head_cams, subject)
        measures = head_measures(model, subject.vertices)
        truth = {
            "schema_version": SCHEMA_VERSION,
            "config": dataclasses.asdict(cfg),
            "model": model.name,
            "alpha": subject.alpha.tolist(),
            "deformation_rms_mm": float(
                np.sqrt((np.linalg.norm(subject.deformation, axis=1) ** 2).mean())
            ),
            "units": "mm",
            "world_frame": "model space of the subject: mm, y up, +z out of the face",
            "intrinsics": {
                "K": K.tolist(),
                "width": cfg.width,
                "height": cfg.height,
                "model": "PINHOLE",
            },
            "frames": [
                {
                    "index": i,
                    "cam_from_world": cam.cam_from_world.tolist(),
                    "yaw_deg": float(yaw[i]),
                    "elevation_deg": float(elev[i]),
                }
                for i, cam in enumerate(head_cams)
            ],
            "landmarks": landmark_truth(subject, head_cams, world.scene),
            "measures": {k: v for k, v in measures.items()},
        }
        if hair is not None:
            on = hair.covered
            truth["hair"] = {
                "style": hair.style,
                "colour": hair.colour,
                "thickness_mean_mm": round(float(hair.thickness[on].mean()), 3)
                if on.any()
                else 0.0,
                "thickness_max_mm": round(float(hair.thickness.max()), 3),
                "covered_vertices": int(on.sum()),
                "outer_mesh": "outer.ply",
                "per_vertex": "hair.npz",
            }
        if subject.lesion_centre is not None:
            truth["lesion"] = {
                "centre_mm": subject.lesion_centre.tolist(),
                "radius_mm": cfg.lesion_mm,
                "albedo_factor": LESION_RGB.tolist(),
            }
        if cfg.lidar:
            truth["lidar"] = {
                "file": "lidar.db3",
                "depth_units_m": 0.001,
                "width": LIDAR_SIZE[0],
                "height": LIDAR_SIZE[1],
                "frames": lidar_capture(
                    cfg,
                    world,
                    subject,
                    renderer.light,
                    renderer.ambient,
                    centre,
                    tmp / "truth" / "lidar.db3",
                ),
            }
        if poses is not None:
            # the room's cameras and the sitter's pose in the room, frame by frame
            truth["sway"] = {
                **motion_figures(poses, centre),
                "head_centre_mm": centre.tolist(),
                "room_from_head": [_matrix(*p).tolist() for p in poses],
                "cam_from_room": [c.cam_from_world.tolist() for c in cams],
            }
        annotation = annotation_from_truth(model, subject.vertices, head_cams, yaw, elev)
        truth["ratios"] = annotation["truth_ratios"]
        atomic.write_json(tmp / "truth" / "annotations.json", annotation["annotation"])
        atomic.write_json(tmp / "truth" / "truth.json", truth)
    log.info(
        "synth seed %d session %d: %d frames %dx%d in %.1f s -> %s",
        cfg.seed,
        cfg.session,
        cfg.n_frames,
        cfg.width,
        cfg.height,
        time.perf_counter() - t0,
        out_dir,
    )
    return out_dir


def _matrix(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = R, t
    return m


@dataclass
class _FrameJob:
    renderer: Renderer
    cams: list[Camera]  # in the room
    head_cams: list[Camera]  # relative to the head
    poses: list | None  # the sitter's, per frame (None: still)
    exposure: np.ndarray
    cfg: SynthConfig
    centre: np.ndarray


_FRAME_JOB: _FrameJob | None = None  # set for the forked workers of one run()


def _render_frame(i: int) -> np.ndarray:
    job = _FRAME_JOB
    assert job is not None
    pose = None if job.poses is None else job.poses[i]
    img, _ = job.renderer.render(job.cams[i], exposure=float(job.exposure[i]), pose=pose)
    if job.cfg.motion_blur and i > 0:
        img = _motion_blur(img, job.head_cams[i - 1], job.head_cams[i], job.centre)
    if job.cfg.noise_sd > 0:
        rng = np.random.default_rng([job.cfg.seed, job.cfg.session, 2, i])
        img = np.clip(img + rng.normal(0, job.cfg.noise_sd, img.shape), 0, 255).astype(np.uint8)
    return img


LIDAR_SIZE = (640, 480)  # L515 depth resolution
LIDAR_HFOV_DEG = 70.0


def lidar_capture(
    cfg: SynthConfig,
    world: World,
    subject: Subject,
    light: np.ndarray,
    ambient: float,
    centre: np.ndarray,
    path: Path,
) -> list[dict[str, Any]]:
    """Write a RealSense-style depth + colour recording of the subject: a full circle
    at 0.5 m, 15 degrees above the head's centre, depth with L515-like noise (Gaussian, 0.5 mm plus
    0.1% of the range; dropouts at grazing angles and at random). Returns the
    recording's camera poses (world mm)."""
    from headfit.capture.realsense import write_recording

    rng = np.random.default_rng([cfg.seed, cfg.session, 5381])
    w, h = LIDAR_SIZE
    f = 0.5 * w / np.tan(np.radians(LIDAR_HFOV_DEG) / 2)
    K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
    renderer = Renderer(world, subject, w, h, K, light, ambient)
    depths, colours, poses = [], [], []
    # A full circle 15 degrees above the head's centre, as a ground-truth scan would
    # be: it sees the back and the top of the scalp too.
    for i, yaw in enumerate(np.linspace(-180, 180, cfg.lidar_frames, endpoint=False)):
        a, e = np.radians(yaw), np.radians(15.0)
        eye = centre + 500.0 * np.array([np.sin(a) * np.cos(e), np.sin(e), np.cos(a) * np.cos(e)])
        R, t = look_at(eye, centre)
        cam = Camera.pinhole(K, w, h, R, t)
        img, _ = renderer.render(cam)
        d_world = renderer.d_cam @ R.astype(np.float32)
        rays = np.concatenate(
            [np.broadcast_to(cam.centre.astype(np.float32), d_world.shape), d_world], 1
        )
        hit = world.scene.cast(rays)
        z = np.where(hit["hit"], hit["t_hit"] * renderer.d_cam[:, 2], 0.0)
        cos = np.abs(np.einsum("ij,ij->i", hit["primitive_normals"], d_world))
        z = z + rng.normal(0, 1, z.shape) * (0.5 + 0.001 * z)
        z[(cos < 0.2) | (rng.uniform(size=z.shape) < 0.01) | (z > 9000)] = 0
        depths.append(np.round(z).astype(np.uint16).reshape(h, w))
        colours.append(img)
        poses.append({"index": i, "cam_from_world": cam.cam_from_world.tolist()})
    write_recording(path, depths, colours, K, fps=30)
    return poses


def _motion_blur(img: np.ndarray, prev: Camera, cam: Camera, centre: np.ndarray) -> np.ndarray:
    """Blur along the image motion of the head centre over half a frame interval."""
    a, _ = prev.project(centre[None])
    b, _ = cam.project(centre[None])
    d = (b - a)[0] * 0.5
    length = int(np.ceil(np.linalg.norm(d)))
    if length < 2:
        return img
    k = np.zeros((2 * length + 1, 2 * length + 1), np.float32)
    c = np.array([length, length], float)
    cv2.line(k, tuple((c - d).astype(int)), tuple((c + d).astype(int)), 1.0, 1)
    return cv2.filter2D(img, -1, k / k.sum())


def load_truth(folder: Path | str) -> dict[str, Any]:
    return json.loads((Path(folder) / "truth" / "truth.json").read_text())
