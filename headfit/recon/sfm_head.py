"""Cameras relative to the head, not the room.

SfM places every frame against what most of its features see, and in a room that is
the walls: a sitter who sways by a few mm and turns by a degree or two moves
relative to those walls, so cameras placed against the room are wrong relative to
the head by as much, and G, the silhouettes and the fit blur with them (a 5 mm / 2
degree sway: cameras 4.1 mm off relative to the head, S_final's scalp twice as far
from the truth as a still sitter's).

So after the first SfM (the room's) the head gets a model of its own:

1. Head features: SIFT in the disc that the sphere of `head_radius` camera distances
   around the orbit's centre (the point the cameras look at) projects to, at the
   frame's resolution, with a lower contrast threshold than the room's
   (`head_contrast`): skin is of low contrast, and the room's SfM, whose features
   the walls take, puts about 600 of its 21,000 points on the head.
2. Head matches: the disc also holds the wall behind the head. Each match is
   triangulated on its own pair of views with the room's cameras and kept where
   its two rays meet inside the head's sphere: a sway moves the head by mm between
   two views, the room is a metre and more away, so a pair tells them apart either
   way. The pairs are then verified anew on those matches alone (COLMAP's
   two-view geometry), which finds the head's relative motion, not the room's.
3. A model of the head alone: the same mapping as the room's on those matches, then
   the frames between keyframes registered by tracking against it.

The head's model replaces the room's when it registers at least `head_min_registered`
of the keyframes the room's did (else the room's stays, and the summary says why).
On the benchmark's sitter (seed 1, 250 frames at 1080p) with a 5 mm / 2 degree sway,
the cameras came to 0.85 mm from the truth relative to the head (median) against the
room's 4.1 mm, G to 0.59 mm against 2.21 mm.

The sitter's motion relative to the room is what separates the two models: with the
head's model brought onto the room's by a similarity (camera centres), each frame's
room-from-head transform is inv(room camera) o head camera; the head's centre under
those transforms, around its mean, gives the motion's 95th percentile and largest
shift (in the written model's units: QC turns them into mm with the fit's scale) and
the turn in degrees.

Geometry: discs in frame pixels; points, cameras and shifts in SfM space.
"""

from __future__ import annotations

import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from headfit.core.errors import InputError
from headfit.core.log import get_logger
from headfit.recon.sfm_config import SfmConfig

log = get_logger()
MIN_DISC_PX = 400  # the head's disc, as SIFT's first octave sees it (px)


def _centre(rec) -> tuple[np.ndarray, float]:
    """The point the registered cameras look at (SfM space) and their median
    distance from it."""
    from headfit.core.geometry import axes_convergence

    ims = [im for im in rec.images.values() if im.has_pose]
    centres = np.array([im.projection_center() for im in ims])
    axes = np.array([im.cam_from_world().rotation.matrix()[2] for im in ims])
    centre = axes_convergence(centres, axes)
    return centre, float(np.median(np.linalg.norm(centres - centre, axis=1)))


@dataclass(frozen=True)
class Disc:
    """Where the head can be in one frame: the disc (frame pixels) that the head's
    sphere projects to. Frames keep this, not a mask: a mask per keyframe of a
    photo set is hundreds of MB."""

    u: float
    v: float
    radius_px: float
    width: int
    height: int

    def mask(self) -> np.ndarray:
        """(height, width) bool, clipped to the frame."""
        m = np.zeros((self.height, self.width), np.uint8)
        centre = (int(round(self.u)), int(round(self.v)))
        cv2.circle(m, centre, int(np.ceil(self.radius_px)), 1, -1)
        return m > 0

    def span_px(self) -> float:
        """The diameter of a disc of the clipped disc's area (px)."""
        return float(2 * np.sqrt(self.mask().sum() / np.pi))


def head_discs(rec, cfg: SfmConfig, centre: np.ndarray, distance: float) -> dict[str, Disc]:
    """Frame name -> the disc of every registered image of `rec` (the room's model)
    that the sphere of `head_radius` camera distances around `centre` projects to."""
    from headfit.core.cameras import camera_of, project

    radius = cfg.head_radius * distance
    discs = {}
    for im in rec.images.values():
        if not im.has_pose:
            continue
        camera = camera_of(rec, im)
        uv, z = project(centre[None], camera)
        uv, z = uv[0], float(z[0])
        if z <= radius:
            continue  # the camera is inside the head's sphere: no disc to speak of
        r_px = camera.focal * radius / np.sqrt(z**2 - radius**2)
        discs[im.name] = Disc(float(uv[0]), float(uv[1]), r_px, camera.width, camera.height)
    return discs


def keep_head_matches(
    db_path: Path, rec, radius: float, centre: np.ndarray, pairs_path: Path
) -> dict[str, int]:
    """Keep the matches of the database `db_path` whose two rays, with the room's
    cameras `rec`, meet within the head's sphere (`radius` around `centre`, SfM
    space), and drop every two-view geometry;
    the pairs left are written to `pairs_path` for verification anew.

    Each match is triangulated on its own pair of views (the midpoint of the two
    rays): a sway moves the head by millimetres between two views, while the room is
    a metre and more away, so the pair tells the head from the room either way. Rays
    within 1 degree of each other meet anywhere along them: such matches go."""
    import pycolmap

    posed = {im.name: im for im in rec.images.values() if im.has_pose}
    db = pycolmap.Database.open(str(db_path))
    try:
        images = {im.image_id: im for im in db.read_all_images()}
        rays: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        for iid, dim in images.items():
            im = posed.get(dim.name)
            if im is None:
                continue
            kp = db.read_keypoints(iid)[:, :2].astype(np.float64)
            n = rec.cameras[im.camera_id].cam_from_img(kp)  # normalised, undistorted
            R = im.cam_from_world().rotation.matrix()
            d = np.c_[n, np.ones(len(n))] @ R  # world directions
            rays[iid] = (im.projection_center(), d / np.linalg.norm(d, axis=1, keepdims=True))
        pair_ids, all_matches = db.read_all_matches()
        db.clear_two_view_geometries()
        db.clear_matches()
        kept_pairs, n_in, n_kept = [], 0, 0
        for pid, m in zip(pair_ids, all_matches, strict=True):
            i1, i2 = pycolmap.pair_id_to_image_pair(pid)
            n_in += len(m)
            if i1 not in rays or i2 not in rays or not len(m):
                continue
            (o1, d1), (o2, d2) = rays[i1], rays[i2]
            a, b = d1[m[:, 0]], d2[m[:, 1]]
            # closest points of the two rays o1 + s a, o2 + t b
            w = o1 - o2
            ab, aw, bw = np.sum(a * b, axis=1), a @ w, b @ w
            den = 1.0 - ab**2
            ok = den > np.sin(np.radians(1.0)) ** 2
            den = np.where(ok, den, 1.0)
            s_ = (ab * bw - aw) / den
            t_ = (bw - ab * aw) / den
            mid = 0.5 * (o1 + s_[:, None] * a + o2 + t_[:, None] * b)
            ok &= (s_ > 0) & (t_ > 0) & (np.linalg.norm(mid - centre, axis=1) < radius)
            keep = np.ascontiguousarray(m[ok], dtype=np.uint32)
            if len(keep) >= 15:  # COLMAP's least for a pair to count
                db.write_matches(i1, i2, keep)
                kept_pairs.append((images[i1].name, images[i2].name))
                n_kept += len(keep)
    finally:
        db.close()
    pairs_path.write_text("".join(f"{a} {b}\n" for a, b in kept_pairs))
    return {"matches": n_in, "head_matches": n_kept, "pairs": len(kept_pairs)}


def write_head_features(
    db_path: Path, frames_dir: Path, discs: dict[str, Disc], cfg: SfmConfig
) -> list[int]:
    """Replace every image's features in the database `db_path` (a copy of the room's)
    by SIFT inside its head's disc (none where there is no disc), and drop its matches;
    returns the feature counts. Frames are read and described `cfg.threads` at a
    time (OpenCV frees the GIL) and written in name order."""
    from concurrent.futures import ThreadPoolExecutor

    import pycolmap

    from headfit.recon.sift import sift_in_mask

    def features(name: str) -> tuple[np.ndarray, np.ndarray]:
        mask = discs[name].mask() if name in discs else None
        if mask is None or not mask.any():
            return np.zeros((0, 4), np.float32), np.zeros((0, 128), np.uint8)
        grey = cv2.imread(str(frames_dir / name), cv2.IMREAD_GRAYSCALE)
        if grey is None:
            raise InputError(frames_dir / name, "cannot be read as an image")
        if grey.shape != mask.shape:
            raise InputError(frames_dir / name, "its size is not its camera's")
        ys, xs = np.nonzero(mask)
        side = max(np.ptp(xs), np.ptp(ys)) + 1
        # SIFT's pyramid from half the frame's resolution (first octave 0, as the
        # room's), or from the frame's own where that leaves the head's disc under
        # MIN_DISC_PX: a small head (a 540p video) has its texture at the finest scale
        octave = 0 if side / 2 >= MIN_DISC_PX else -1
        return sift_in_mask(grey, mask, cfg.head_max_features, cfg.head_contrast, octave, cells=256)

    db = pycolmap.Database.open(str(db_path))
    counts = []
    prev = cv2.getNumThreads()
    cv2.setNumThreads(1)  # the parallelism is across frames
    try:
        db.clear_two_view_geometries()
        db.clear_matches()
        db.clear_descriptors()
        db.clear_keypoints()
        images = sorted(db.read_all_images(), key=lambda i: i.name)
        with ThreadPoolExecutor(max(1, cfg.threads)) as pool:
            for im, (kp, desc) in zip(
                images, pool.map(features, [im.name for im in images]), strict=True
            ):
                counts.append(len(kp))
                db.write_keypoints(im.image_id, kp)
                db.write_descriptors(
                    im.image_id,
                    pycolmap.FeatureDescriptors(pycolmap.FeatureExtractorType.SIFT, desc),
                )
    finally:
        cv2.setNumThreads(prev)
        db.close()
    return counts


def _pose(rig) -> np.ndarray:
    m = np.eye(4)
    m[:3, :4] = rig.matrix()
    return m


def sitter_motion(room, head, centre: np.ndarray) -> dict[str, Any] | None:
    """How the head moved relative to the room: the shift of the head's centre
    `centre` (SfM space of `room`) around its mean position, 95th percentile and
    largest (in the units of `head`; `room_per_head` turns them into the room's),
    and the turn from the mean orientation (degrees), over the frames both models
    registered; None for fewer than 3 of them."""
    from scipy.spatial.transform import Rotation

    from headfit.core.geometry import umeyama

    rooms = {im.name: im for im in room.images.values() if im.has_pose}
    heads = {im.name: im for im in head.images.values() if im.has_pose}
    names = sorted(set(rooms) & set(heads))
    if len(names) < 3:
        return None
    # The head's model onto the room's. Its gauge is free, so the motion is what a
    # similarity of the camera centres leaves: a drift in step with the orbit (a
    # first harmonic of the azimuth) looks like another orbit and is not counted.
    sim = umeyama(
        np.array([heads[n].projection_center() for n in names]),
        np.array([rooms[n].projection_center() for n in names]),
    )
    room_from_head = np.eye(4)  # the head's model onto the room's, rigid part
    room_from_head[:3, :3], room_from_head[:3, 3] = sim.R, sim.t
    head_from_room = np.linalg.inv(room_from_head)
    moved = []
    for n in names:
        cam_head = _pose(heads[n].cam_from_world())
        cam_head[:3, 3] *= sim.s  # in the room's units
        # the head at this frame, in the room: inv(room camera) o head camera
        moved.append(np.linalg.inv(_pose(rooms[n].cam_from_world())) @ cam_head @ head_from_room)
    moved = np.array(moved)
    at = moved[:, :3, :3] @ centre + moved[:, :3, 3]
    shift = np.linalg.norm(at - at.mean(axis=0), axis=1)
    turns = Rotation.from_matrix(moved[:, :3, :3])
    turn = np.degrees((turns * turns.mean().inv()).magnitude())
    return {
        "frames": len(names),
        # in the head's model's units (the model written): QC's mm come from the fit
        "shift_p95": float(np.percentile(shift, 95) / sim.s),
        "shift_max": float(shift.max() / sim.s),
        "room_per_head": float(sim.s),  # the two models' units
        "turn_p95_deg": round(float(np.percentile(turn, 95)), 3),
        "turn_max_deg": round(float(turn.max()), 3),
    }


def head_model(
    room,
    db_path: Path,
    frames_dir: Path,
    names: list[str],
    keys: list[str],
    cfg: SfmConfig,
    mode: str,
) -> tuple[Any, dict[str, Any]]:
    """The head's own model (or the room's, when the head's falls short) and the
    record of what was done: `used` (which model), the reason, counts, the sitter's
    motion and timings. `room` is the room's model of the keyframes."""
    from headfit.recon.sfm_mapping import match, reconstruct, register_rest, verify_matches

    # scratch (the head's database, its mapping) beside the room's, removed after
    with tempfile.TemporaryDirectory(prefix=".head.", suffix=".tmp", dir=db_path.parent) as tmp:
        work = Path(tmp)
        record: dict[str, Any] = {"used": "room"}
        timings: dict[str, float] = {}
        centre, distance = _centre(room)
        discs = head_discs(room, cfg, centre, distance)
        disc = float(np.median([d.span_px() for d in discs.values()] or [0]))
        record["disc_px"] = round(disc, 1)
        if disc < cfg.head_min_disc_px:
            # too few pixels on the head for its own features to place the cameras
            # better than the room's (a 640x360 still orbit's came out 35% worse)
            record["reason"] = (
                f"the head's disc spans {disc:.0f} px of the frame (below "
                f"sfm.head_min_disc_px {cfg.head_min_disc_px}): the cameras are the room's"
            )
            return room, record
        head_db = work / "head.db"
        shutil.copyfile(db_path, head_db)
        t0 = time.perf_counter()
        counts = write_head_features(head_db, frames_dir, discs, cfg)
        timings["features_s"] = round(time.perf_counter() - t0, 2)
        record["features_median"] = int(np.median(counts)) if counts else 0
        t0 = time.perf_counter()
        match(head_db, keys, cfg, work, mode)
        radius = cfg.head_radius * distance
        kept = keep_head_matches(head_db, room, radius, centre, work / "head_pairs.txt")
        record["matches"] = kept
        record["timings"] = timings
        if kept["pairs"] == 0:
            record["reason"] = (
                "no pair of frames shares 15 matches on the head: the cameras are the room's"
            )
            log.warning("head frame: %s", record["reason"])
            return room, record
        verify_matches(head_db, work / "head_pairs.txt", cfg)
        timings["matching_s"] = round(time.perf_counter() - t0, 2)
        t0 = time.perf_counter()
        best, _ = reconstruct(head_db, frames_dir, len(keys), cfg, work / "head_mapping")
        timings["mapping_s"] = round(time.perf_counter() - t0, 2)
        record["timings"] = timings
        n_room = room.num_reg_images()
        n_head = best[0].num_reg_images() if best is not None else 0
        record["registered_keyframes"] = {"room": n_room, "head": n_head}
        # the motion is measured on what the head's model registered, used or not:
        # a sitter who moved while the cameras stay the room's is what QC must see
        motion, room_per_head, rel = None, 1.0, 0.0
        if best is not None:
            motion = sitter_motion(room, best[0], centre)
        if motion is not None:
            room_per_head = motion.pop("room_per_head")
            rel = motion["shift_p95"] * room_per_head / distance  # of the orbit's size
            motion["shift_p95_rel"] = round(rel, 6)
        record["motion"] = motion
        keep_room = ""
        if n_head < cfg.head_min_registered * n_room:
            keep_room = (
                f"the head's own features registered {n_head} of the {n_room} keyframes the "
                f"room's did (below sfm.head_min_registered {cfg.head_min_registered:g}): "
                "the cameras are the room's"
            )
            log.warning("head frame: %s", keep_room)
        elif motion is not None and rel < cfg.head_min_motion:
            keep_room = (
                f"the sitter held still: the head moved by {rel:.2%} of the camera "
                f"distance relative to the room, below sfm.head_min_motion "
                f"{cfg.head_min_motion:.2%}; the room's cameras, placed by more "
                "features, stay"
            )
        if keep_room:
            if motion is not None:
                motion["frames_measured"] = n_head
                for k in ("shift_p95", "shift_max"):  # in the units of the model kept
                    motion[k] *= room_per_head
            record["reason"] = keep_room
            return room, record
        head = best[0]
        if len(keys) < len(names):
            t0 = time.perf_counter()
            record["tracked"] = register_rest(head, frames_dir, names, keys, cfg)["tracked"]
            timings["tracking_s"] = round(time.perf_counter() - t0, 2)
        record.update(
            used="head",
            reason="the head's own features placed the cameras",
            points3d=head.num_points3D(),
        )
        return head, record
