"""Intel RealSense recordings (`.bag` ROS1, `.db3` ROS2) with pyrealsense2.

`read_recording` plays a recording back frame by frame (not in real time) and
returns depth (aligned to colour when both streams exist) with intrinsics and the
depth scale. `write_recording` writes depth and colour frames as a genuine
RealSense recording through a `software_device` and a `recorder` (pyrealsense2
2.59 records the ROS2 `.db3` format; it reads both).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from headfit.core.errors import InputError


@dataclass
class Intrinsics:
    width: int
    height: int
    fx: float
    fy: float
    ppx: float  # principal point, pixels (RealSense convention: centre of pixel 0 at 0)
    ppy: float

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.ppx], [0, self.fy, self.ppy], [0, 0, 1.0]])


@dataclass
class Recording:
    depth_m: list[np.ndarray]  # per frame (H, W) float32 metres, 0 = no data
    color: list[np.ndarray]  # per frame (H, W, 3) uint8 RGB (empty without colour)
    depth_intrinsics: Intrinsics  # of the depth as returned (colour's when aligned)
    color_intrinsics: Intrinsics | None
    depth_scale: float  # metres per raw depth unit
    aligned_to_color: bool
    timestamps_ms: list[float]


def _intr(p) -> Intrinsics:
    i = p.as_video_stream_profile().get_intrinsics()
    return Intrinsics(i.width, i.height, i.fx, i.fy, i.ppx, i.ppy)


def read_recording(
    path: Path | str, align: bool = True, max_frames: int | None = None
) -> Recording:
    """All depth frames of a recording, each with the colour frame nearest in time.

    With `align` (and a colour stream), depth is registered to the colour camera
    (deprojected with the depth intrinsics, moved by the recorded depth-to-colour
    extrinsics, projected with the colour intrinsics, nearest surface kept).
    Raises `InputError` for a missing or corrupt file.
    """
    import pyrealsense2 as rs

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "RealSense recording not found")
    if path.stat().st_size == 0:
        raise InputError(path, "empty RealSense recording")
    ctx = rs.context()
    try:
        dev = ctx.load_device(str(path))
    except RuntimeError as exc:
        raise InputError(path, f"not a readable RealSense recording ({exc})") from exc
    playback = dev.as_playback()
    playback.set_real_time(False)  # before any sensor starts: wait for us, drop nothing
    chosen: dict = {}
    for sensor in dev.query_sensors():
        for prof in sensor.get_stream_profiles():
            if prof.stream_type() in (rs.stream.depth, rs.stream.color):
                chosen.setdefault(prof.stream_type(), (sensor, prof))
    if rs.stream.depth not in chosen:
        raise InputError(path, "recording has no depth stream")
    depth_sensor, depth_prof = chosen[rs.stream.depth]
    depth_scale = float(depth_sensor.as_depth_sensor().get_depth_scale())
    queue = rs.frame_queue(4096, keep_frames=True)
    by_sensor: dict[int, tuple] = {}
    for sensor, prof in chosen.values():
        by_sensor.setdefault(id(sensor), (sensor, []))[1].append(prof)
    raw_depth: list[tuple[float, np.ndarray]] = []
    raw_color: list[tuple[float, np.ndarray]] = []
    opened, started = [], []
    try:
        # Playback starts with the first sensor started: a frame of a stream whose
        # sensor is not started yet is lost (seen: the only colour frame, 1 read in
        # 20). So every sensor is opened and started while playback is paused.
        for sensor, profs in by_sensor.values():
            sensor.open(profs)
            opened.append(sensor)
        playback.pause()
        for sensor in opened:
            sensor.start(queue)
            started.append(sensor)
        playback.resume()
        idle = 0
        # Playback can hand the same frame over twice (seen on a slower machine: every
        # depth frame twice); a frame is known by its stream and number.
        seen: set[tuple[int, int]] = set()
        while idle < 20 and (max_frames is None or len(raw_depth) < max_frames):
            ok, f = queue.try_wait_for_frame(100)
            if not ok:
                idle += 1 if playback.current_status() == rs.playback_status.stopped else 0
                continue
            idle = 0
            kind = f.get_profile().stream_type()
            key = (int(kind), int(f.get_frame_number()))
            if key in seen:
                continue
            seen.add(key)
            data = np.asanyarray(f.get_data()).copy()
            if kind == rs.stream.depth:
                raw_depth.append((f.get_timestamp(), data))
            elif kind == rs.stream.color:
                fmt = f.get_profile().format()
                raw_color.append(
                    (f.get_timestamp(), data[..., ::-1].copy() if fmt == rs.format.bgr8 else data)
                )
    finally:
        for sensor in started:
            sensor.stop()
        for sensor in opened:
            sensor.close()
    if not raw_depth:
        raise InputError(path, "recording holds no depth frames")
    raw_depth.sort(key=lambda x: x[0])
    raw_color.sort(key=lambda x: x[0])
    d_intr = _intr(depth_prof)
    c_intr = _intr(chosen[rs.stream.color][1]) if rs.stream.color in chosen else None
    depth, color = [], []
    for stamp, d in raw_depth:
        dm = d.astype(np.float32) * depth_scale
        if raw_color:
            ci = int(np.argmin([abs(t - stamp) for t, _ in raw_color]))
            color.append(raw_color[ci][1])
        if align and c_intr is not None:
            ex = depth_prof.get_extrinsics_to(chosen[rs.stream.color][1])
            R = np.array(ex.rotation, dtype=np.float64).reshape(3, 3).T  # column-major
            t = np.array(ex.translation, dtype=np.float64)
            dm = register_depth(dm, d_intr, c_intr, R, t)
        depth.append(dm)
    aligned = bool(align and c_intr is not None)
    return Recording(
        depth,
        color,
        c_intr if aligned else d_intr,
        c_intr,
        depth_scale,
        aligned,
        [t for t, _ in raw_depth],
    )


def register_depth(
    depth_m: np.ndarray, d: Intrinsics, c: Intrinsics, R: np.ndarray, t: np.ndarray
) -> np.ndarray:
    """Depth (metres) of the depth camera resampled into the colour camera
    (`x_color = R @ x_depth + t`, metres), keeping the nearest surface per pixel."""
    v, u = np.nonzero(depth_m > 0)
    z = depth_m[v, u].astype(np.float64)
    x = (u - d.ppx) / d.fx * z
    y = (v - d.ppy) / d.fy * z
    p = np.stack([x, y, z], axis=1) @ R.T + t
    ok = p[:, 2] > 0
    p = p[ok]
    uc = np.round(p[:, 0] / p[:, 2] * c.fx + c.ppx).astype(np.int64)
    vc = np.round(p[:, 1] / p[:, 2] * c.fy + c.ppy).astype(np.int64)
    inside = (uc >= 0) & (uc < c.width) & (vc >= 0) & (vc < c.height)
    uc, vc, zc = uc[inside], vc[inside], p[inside, 2]
    out = np.full(c.width * c.height, np.inf)
    np.minimum.at(out, vc * c.width + uc, zc)
    out[~np.isfinite(out)] = 0.0
    return out.reshape(c.height, c.width).astype(np.float32)


def write_recording(
    path: Path | str,
    depth_mm: list[np.ndarray],
    color_rgb: list[np.ndarray],
    K: np.ndarray,
    fps: int = 30,
) -> Path:
    """Write depth (uint16 mm, H x W) and colour (uint8 RGB) frames, same intrinsics
    `K` for both streams (depth registered to colour), as a RealSense recording."""
    import gc

    from headfit.core import atomic

    path = Path(path)
    with atomic.atomic_file(path, path.suffix or ".db3") as tmp:
        tmp.unlink()  # the recorder creates the file itself
        _record(tmp, depth_mm, color_rgb, K, fps)
        # The recorder writes its file when the last reference to it (and to the
        # software device and sensors it wraps) is gone.
        gc.collect()
    return path


def _record(
    path: Path, depth_mm: list[np.ndarray], color_rgb: list[np.ndarray], K: np.ndarray, fps: int
) -> None:
    import pyrealsense2 as rs

    h, w = depth_mm[0].shape
    intr = rs.intrinsics()
    intr.width, intr.height = w, h
    intr.fx, intr.fy, intr.ppx, intr.ppy = (
        float(K[0, 0]),
        float(K[1, 1]),
        float(K[0, 2]),
        float(K[1, 2]),
    )
    intr.model = rs.distortion.none
    intr.coeffs = [0.0] * 5
    dev = rs.software_device()
    depth_sensor = dev.add_sensor("Depth")
    depth_sensor.add_read_only_option(rs.option.depth_units, 0.001)
    color_sensor = dev.add_sensor("Color")
    dvs = rs.video_stream()
    dvs.type, dvs.index, dvs.uid = rs.stream.depth, 0, 0
    dvs.width, dvs.height, dvs.fps, dvs.bpp, dvs.fmt = w, h, fps, 2, rs.format.z16
    dvs.intrinsics = intr
    cvs = rs.video_stream()
    cvs.type, cvs.index, cvs.uid = rs.stream.color, 0, 1
    cvs.width, cvs.height, cvs.fps, cvs.bpp, cvs.fmt = w, h, fps, 3, rs.format.rgb8
    cvs.intrinsics = intr
    d_prof = depth_sensor.add_video_stream(dvs).as_video_stream_profile()
    c_prof = color_sensor.add_video_stream(cvs).as_video_stream_profile()
    ex = rs.extrinsics()
    ex.rotation = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0]
    ex.translation = [0.0, 0.0, 0.0]
    d_prof.register_extrinsics_to(c_prof, ex)
    recorder = rs.recorder(str(path), dev)
    sync = rs.syncer()
    depth_sensor.open(d_prof)
    color_sensor.open(c_prof)
    depth_sensor.start(sync)
    color_sensor.start(sync)
    keep = []  # pixel buffers must outlive on_video_frame
    for i, (d, c) in enumerate(zip(depth_mm, color_rgb, strict=True)):
        for sensor, prof, data, bpp in (
            (depth_sensor, d_prof, np.ascontiguousarray(d, np.uint16), 2),
            (color_sensor, c_prof, np.ascontiguousarray(c, np.uint8), 3),
        ):
            f = rs.software_video_frame()
            f.pixels = data
            keep.append(data)
            f.bpp = bpp
            f.stride = w * bpp
            f.timestamp = i * 1000.0 / fps
            f.domain = rs.timestamp_domain.hardware_clock
            f.frame_number = i
            f.profile = prof
            sensor.on_video_frame(f)
    for sensor in (depth_sensor, color_sensor):
        sensor.stop()
        sensor.close()
    del recorder, sync, depth_sensor, color_sensor, d_prof, c_prof, dev
