"""The frames stage on videos and image folders made in the test, and on bad input."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import run_cli
from media import coded_frame, decode_index, with_display_rotation, write_exif_image, write_video

from headfit.capture import frames
from headfit.core.errors import ConfigError, InputError


def test_uniform_indices_are_spread_and_distinct():
    idx = frames.uniform_indices(1800, 250)
    assert len(idx) == 250 and len(set(idx.tolist())) == 250
    gaps = np.diff(idx)
    assert gaps.min() >= 7 and gaps.max() <= 8  # 1800/250 = 7.2
    assert idx[0] == 3 and idx[-1] == 1796  # centred bins
    assert frames.uniform_indices(40, 250).tolist() == list(range(40))
    assert frames.uniform_indices(0, 10).size == 0


def test_video_sampling_counts_indices_and_content(tmp_path: Path):
    video = write_video(tmp_path / "v.mp4", n=200, fps=25)
    meta_path = frames.run(video, tmp_path / "out", frames.FramesConfig(n_frames=50))
    meta = json.loads(meta_path.read_text())
    assert meta["source_type"] == "video"
    assert meta["total_frames"] == 200 and meta["n_frames"] == 50
    assert meta["fps"] == pytest.approx(25.0)
    expected = frames.uniform_indices(200, 50).tolist()
    assert [f["source_index"] for f in meta["frames"]] == expected
    files = sorted((tmp_path / "out" / "frames").iterdir())
    assert [f.name for f in files] == [f"{k:04d}.jpg" for k in range(50)]
    for rec in meta["frames"]:
        img = cv2.imread(str(tmp_path / "out" / "frames" / rec["file"]))
        # the JPEG holds the very frame it claims to
        assert decode_index(img) == rec["source_index"]
        assert rec["timestamp_s"] == pytest.approx(rec["source_index"] / 25.0)
        assert (rec["width"], rec["height"]) == (320, 240)


def test_fewer_frames_than_requested_takes_all(tmp_path: Path):
    video = write_video(tmp_path / "v.mp4", n=40)
    meta = json.loads(
        frames.run(video, tmp_path / "o", frames.FramesConfig(n_frames=250)).read_text()
    )
    assert meta["n_frames"] == 40 and meta["n_requested"] == 250
    assert [f["source_index"] for f in meta["frames"]] == list(range(40))


def test_resize_by_longest_side(tmp_path: Path):
    video = write_video(tmp_path / "v.mp4", n=35, width=640, height=480)
    meta = json.loads(
        frames.run(video, tmp_path / "o", frames.FramesConfig(n_frames=5, max_side=320)).read_text()
    )
    assert meta["source_size"] == [640, 480]
    assert {(f["width"], f["height"]) for f in meta["frames"]} == {(320, 240)}
    img = cv2.imread(str(tmp_path / "o" / "frames" / "0000.jpg"))
    assert img.shape == (240, 320, 3)


def test_video_rotation_metadata_is_applied(tmp_path: Path):
    plain = write_video(tmp_path / "plain.mp4", n=32)
    # 90 degrees counter-clockwise display rotation (a phone held in portrait)
    rotated = with_display_rotation(plain, tmp_path / "rot.mp4", 90)
    meta = json.loads(
        frames.run(rotated, tmp_path / "o", frames.FramesConfig(n_frames=4)).read_text()
    )
    assert meta["rotation_deg"] in (90.0, 270.0)
    img = cv2.imread(str(tmp_path / "o" / "frames" / "0000.jpg"))
    assert img.shape[:2] == (320, 240)  # portrait now
    expected = cv2.rotate(
        coded_frame(meta["frames"][0]["source_index"]), cv2.ROTATE_90_COUNTERCLOCKWISE
    )
    # the top-left marker of the source is now bottom-left, as the display shows it
    assert np.abs(img.astype(int) - expected.astype(int)).mean() < 6


def test_image_folder_with_exif_rotation(tmp_path: Path):
    folder = tmp_path / "photos"
    folder.mkdir()
    for i in range(35):
        upright = cv2.cvtColor(coded_frame(i, 240, 320), cv2.COLOR_BGR2RGB)  # portrait 240x320
        write_exif_image(folder / f"IMG_{i + 1}.JPG", upright, orientation=6)
    (folder / "notes.txt").write_text("not an image")
    meta = json.loads(
        frames.run(folder, tmp_path / "o", frames.FramesConfig(n_frames=10)).read_text()
    )
    assert meta["source_type"] == "images" and meta["total_frames"] == 35
    # natural order: IMG_2 before IMG_10
    picked = [f["source_file"] for f in meta["frames"]]
    assert picked == [f"IMG_{i + 1}.JPG" for i in frames.uniform_indices(35, 10)]
    assert all(f["exif_orientation"] == 6 for f in meta["frames"])
    for rec in meta["frames"]:
        img = cv2.imread(str(tmp_path / "o" / "frames" / rec["file"]))
        assert img.shape[:2] == (320, 240)  # upright portrait, as taken
        assert img[:16, :16].mean() > 200  # marker back at top-left
        assert decode_index(img) == rec["source_index"]


def _assert_failed_cleanly(out: Path) -> None:
    assert not (out / "frames.json").exists()
    assert not (out / "frames").exists()
    leftovers = [p.name for p in out.iterdir()] if out.exists() else []
    assert not [n for n in leftovers if "tmp" in n], leftovers


def _truncated(tmp_path: Path) -> Path:
    video = write_video(tmp_path / "full.mp4", n=300, width=640, height=480)
    data = video.read_bytes()
    bad = tmp_path / "truncated.mp4"
    bad.write_bytes(data[: len(data) // 2])
    return bad


def _moov_first(tmp_path: Path) -> Path:
    """A video whose index is at the front, cut in half: opens, then stops decoding."""
    import subprocess

    from media import ffmpeg_exe

    src = write_video(tmp_path / "src.mp4", n=300, width=640, height=480)
    fast = tmp_path / "fast.mp4"
    subprocess.run(
        [
            ffmpeg_exe(),
            "-y",
            "-loglevel",
            "error",
            "-i",
            str(src),
            "-c",
            "copy",
            "-movflags",
            "+faststart",
            str(fast),
        ],
        check=True,
    )
    data = fast.read_bytes()
    bad = tmp_path / "cut.mp4"
    bad.write_bytes(data[: len(data) // 2])
    return bad


def _file(name: str, data: bytes):
    def make(p: Path) -> Path:
        (p / name).write_bytes(data)
        return p / name

    return make


def _folder_without_images(p: Path) -> Path:
    (p / "d").mkdir()
    (p / "d" / "readme.txt").write_text("x")
    return p / "d"


BAD_INPUTS = {
    "missing file": (lambda p: p / "nope.mp4", "not found"),
    "empty file": (_file("e.mp4", b""), "empty file"),
    "text file named .mp4": (_file("t.mp4", b"hello, not a video\n" * 50), "not a readable video"),
    "folder without images": (_folder_without_images, "no images"),
    "too few frames": (lambda p: write_video(p / "short.mp4", n=5), "fewer than frames.min_frames"),
    "too few photos": (
        lambda p: _photos(p, 11),
        "only 11 readable images, fewer than frames.min_photos=12",
    ),
    "truncated video": (_truncated, "video"),
    "truncated video with index first": (_moov_first, "truncated or corrupt"),
    "unsupported type": (_file("a.gif", b"GIF89a"), "unsupported"),
    "unreadable photo leaves too few": (
        lambda p: _folder_with_bad_image(p),
        "only 11 readable images (1 more unreadable, named above), fewer than",
    ),
}


def _photos(p: Path, n: int) -> Path:
    d = p / "photos"
    d.mkdir()
    for i in range(n):
        cv2.imwrite(str(d / f"{i:03d}.jpg"), coded_frame(i))
    return d


def test_a_photo_set_needs_fewer_photos_than_a_video_frames(tmp_path: Path):
    # 12 photos around a head are a capture; 12 frames of a video are not
    meta = frames.run(_photos(tmp_path, 12), tmp_path / "o", frames.FramesConfig(n_frames=30))
    assert json.loads(meta.read_text())["n_frames"] == 12
    with pytest.raises(InputError, match="fewer than frames.min_frames=30"):
        frames.run(write_video(tmp_path / "v.mp4", n=12), tmp_path / "o2", frames.FramesConfig())
    with pytest.raises(ConfigError, match="min_photos"):
        frames.FramesConfig(min_photos=0)


def _folder_with_bad_image(p: Path, n: int = 12) -> Path:
    d = p / "imgs"
    d.mkdir()
    for i in range(n):
        cv2.imwrite(str(d / f"{i:03d}.jpg"), coded_frame(i))
    (d / "000.jpg").write_bytes(b"\xff\xd8 broken")
    return d


@pytest.mark.parametrize("case", sorted(BAD_INPUTS))
def test_bad_input_gives_one_line_error_and_no_output(tmp_path: Path, case: str):
    make, needle = BAD_INPUTS[case]
    src = make(tmp_path)
    out = tmp_path / "out"
    proc = run_cli("frames", "--input", str(src), "--out-dir", str(out), "--n-frames", "30")
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if "error:" in ln]
    assert len(lines) == 1, proc.stderr
    assert str(src) in lines[0] and needle in lines[0], lines[0]
    assert "Traceback" not in proc.stderr
    _assert_failed_cleanly(out)


def test_failure_removes_stale_outputs_of_an_earlier_run(tmp_path: Path):
    good = write_video(tmp_path / "v.mp4", n=40)
    out = tmp_path / "out"
    frames.run(good, out, frames.FramesConfig(n_frames=10))
    assert (out / "frames.json").exists()
    with pytest.raises(InputError):
        frames.run(tmp_path / "missing.mp4", out, frames.FramesConfig(n_frames=10))
    assert not (out / "frames.json").exists() and not (out / "frames").exists()


def test_allow_truncated_uses_the_decodable_part(tmp_path: Path):
    bad = _moov_first(tmp_path)
    meta = json.loads(
        frames.run(
            bad, tmp_path / "o", frames.FramesConfig(n_frames=30, allow_truncated=True)
        ).read_text()
    )
    assert meta["truncated"] is True
    assert 30 <= meta["total_frames"] < 300 and meta["n_frames"] == 30
    for rec in meta["frames"]:
        img = cv2.imread(str(tmp_path / "o" / "frames" / rec["file"]))
        assert decode_index(img) == rec["source_index"]


def test_config_ranges_are_checked():
    with pytest.raises(ConfigError, match="n_frames"):
        frames.FramesConfig(n_frames=0)
    with pytest.raises(ConfigError, match="jpeg_quality"):
        frames.FramesConfig(jpeg_quality=101)
    with pytest.raises(ConfigError, match="unknown keys"):
        frames.FramesConfig.from_dict({"n_frame": 3})


def _exif_photo(path: Path, size=(400, 300), seed=0, **tags) -> None:
    """A random picture with EXIF tags: make, model, focal_mm, f35, plane_res, pixel_x."""
    from PIL import Image

    rng = np.random.default_rng(seed)
    im = Image.fromarray(rng.integers(0, 255, (size[1], size[0], 3), dtype=np.uint8))
    exif = Image.Exif()
    if "make" in tags:
        exif[0x010F] = tags["make"]
        exif[0x0110] = tags["model"]
    sub = exif.get_ifd(0x8769)
    if "f35" in tags:
        sub[0xA405] = tags["f35"]  # FocalLengthIn35mmFilm
    if "focal_mm" in tags:
        sub[0x920A] = tags["focal_mm"]  # FocalLength
    if "plane_res" in tags:
        sub[0xA20E] = tags["plane_res"]  # FocalPlaneXResolution, px per inch
        sub[0xA210] = 2
        sub[0xA002] = tags["pixel_x"]  # PixelXDimension (the camera's own width)
    im.save(path, exif=exif)


def test_exif_focal_reaches_the_sfm_initial_camera(tmp_path: Path):
    """Phones: FocalLengthIn35mmFilm. DSLRs: FocalLength with the sensor width of the
    make and model (the table), or from FocalPlaneXResolution; each frame's camera is
    recorded and becomes its SfM camera group's starting focal length."""
    from headfit.recon.sfm_config import SfmConfig
    from headfit.recon.sfm_database import camera_groups

    photos = tmp_path / "photos"
    photos.mkdir()
    _exif_photo(photos / "a0.jpg", f35=27)
    _exif_photo(photos / "a1.jpg", f35=27, seed=1)
    # a Canon APS-C body at 18 mm (22.3 mm sensor in the table), a portrait photo
    _exif_photo(photos / "b0.jpg", (300, 400), make="Canon", model="Canon EOS 700D", focal_mm=18)
    # a body missing from the table: sensor width from the focal plane resolution
    # (5184 px at 5800 px/inch: 22.70 mm), the photo downscaled from 5184 to 400 px
    _exif_photo(
        photos / "c0.jpg", make="Acme", model="X1", focal_mm=20, plane_res=5800, pixel_x=5184
    )
    _exif_photo(photos / "d0.jpg")  # no EXIF at all
    frames.run(photos, tmp_path / "out", frames.FramesConfig(n_frames=10, min_photos=1))
    meta = json.loads((tmp_path / "out" / "frames.json").read_text())
    cams = {f["source_file"]: f["camera"] for f in meta["frames"]}
    assert cams["a0.jpg"]["focal_35mm"] == 27.0
    assert cams["b0.jpg"]["make"] == "Canon" and cams["b0.jpg"]["sensor_width_mm"] == 22.3
    assert cams["b0.jpg"]["sensor_source"] == "table"
    assert cams["c0.jpg"]["sensor_width_mm"] == pytest.approx(5184 / 5800 * 25.4, abs=1e-3)
    assert cams["c0.jpg"]["sensor_source"] == "focal_plane"
    groups = {g.names[0]: g for g in camera_groups(meta)}
    by_file = {f["source_file"]: f["file"] for f in meta["frames"]}
    assert len(groups) == 4  # the two phone photos share a camera
    assert set(groups[by_file["a0.jpg"]].names) == {by_file["a0.jpg"], by_file["a1.jpg"]}
    want = {
        "a0.jpg": (27 / 36 * 400, "focal_35mm"),
        "b0.jpg": (18 / 22.3 * 400, "focal_mm_table"),
        "c0.jpg": (20 / (5184 / 5800 * 25.4) * 400, "focal_mm_focal_plane"),
        "d0.jpg": (0.8 * 400, "focal_factor"),
    }
    for src, (f, source) in want.items():
        params, got, got_source = groups[by_file[src]].initial_params(SfmConfig())
        assert got == pytest.approx(f, rel=1e-4) and got_source == source  # width to 1 um
        g = groups[by_file[src]]
        assert params == f"{got:.3f},{g.width / 2:.3f},{g.height / 2:.3f},0"


def test_sensor_table_matches_exif_spellings():
    from headfit.capture.exif import sensor_width_mm

    assert sensor_width_mm("Canon", "Canon EOS 700D") == 22.3
    assert sensor_width_mm("NIKON CORPORATION", "NIKON D750") == 35.9
    assert sensor_width_mm("NIKON CORPORATION", "NIKON Z 6_2") == 35.9
    assert sensor_width_mm("SONY", "ILCE-6000") == 23.5
    assert sensor_width_mm("Canon", "Canon EOS 9999D") is None
    assert sensor_width_mm(None, "EOS 700D") is None
