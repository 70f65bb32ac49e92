"""Media as it comes off a phone, each case made in the test: HEIC photos, huge and
16-bit photos, unreadable photos, variable-frame-rate and HDR video, masks in every
common form."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import run_cli
from media import (
    coded_frame,
    decode_index,
    write_exif_image,
    write_hdr_clip,
    write_heic,
    write_vfr_mkv,
)
from PIL import Image

from headfit.capture import frames, photos
from headfit.capture.masks import find_mask, load_mask
from headfit.capture.samples import load_samples
from headfit.core.errors import ConfigError, InputError


def _upright(i: int) -> np.ndarray:
    return cv2.cvtColor(coded_frame(i, 240, 320), cv2.COLOR_BGR2RGB)  # portrait 240x320


def test_heic_photos_are_read_upright_with_their_exif_camera(tmp_path: Path):
    folder = tmp_path / "cohort" / "p01" / "visit1"
    folder.mkdir(parents=True)
    for i in range(14):  # HEIC and JPEG mixed, as an iPhone's camera roll exported
        if i % 2:
            write_exif_image(folder / f"IMG_{i + 1}.JPG", _upright(i), orientation=6)
        else:
            write_heic(folder / f"IMG_{i + 1}.HEIC", _upright(i), 6, **{"0xA405": 26})
    meta = json.loads(
        frames.run(folder, tmp_path / "o", frames.FramesConfig(n_frames=20)).read_text()
    )
    assert meta["total_frames"] == 14 and meta["skipped"] == []
    heic = [f for f in meta["frames"] if f["source_file"].endswith(".HEIC")]
    assert len(heic) == 7
    for rec in meta["frames"]:
        img = cv2.imread(str(tmp_path / "o" / "frames" / rec["file"]))
        assert img.shape[:2] == (320, 240)  # upright portrait
        assert img[:16, :16].mean() > 200  # the marker at the top-left
        assert decode_index(img) == rec["source_index"]
        assert rec["exif_orientation"] == 6 and rec["source_size"] == [240, 320]
    assert all(r["camera"]["focal_35mm"] == 26 and r["camera"]["make"] == "Apple" for r in heic)
    # samples init sees the folder, and counts the HEIC photos
    out = tmp_path / "s.tsv"
    r = run_cli("samples", "init", str(tmp_path / "cohort"), "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert list(load_samples(out).index) == [("p01", "visit1")]


def test_a_huge_photo_is_read_reduced_and_a_bound_names_the_file(tmp_path, monkeypatch):
    big = np.zeros((1200, 1600, 3), np.uint8)
    big[:, :800] = (200, 40, 40)
    path = tmp_path / "huge.jpg"
    Image.fromarray(big).save(path, quality=95)
    # Pillow's own guard (179 MP by default) lowered below this photo's 1.9 MP, and
    # the size above which a JPEG decodes reduced (50 MP) too
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 400_000)
    monkeypatch.setattr(photos, "DRAFT_PIXELS", 1_000_000)
    with pytest.raises(Image.DecompressionBombError):
        Image.open(path)
    photo = photos.read_photo(path, max_side=400)
    assert photo.bgr.shape == (300, 400, 3) and photo.upright_size == (1600, 1200)
    assert abs(int(photo.bgr[150, 100, 2]) - 200) <= 3 and photo.bgr[150, 300, 2] < 5
    assert Image.MAX_IMAGE_PIXELS == 400_000  # restored
    # the frames stage reads such photos at frames.max_photo_side
    folder = tmp_path / "set"
    folder.mkdir()
    for i in range(12):
        Image.fromarray(np.roll(big, 40 * i, axis=1)).save(folder / f"{i:02d}.jpg", quality=90)
    cfg = frames.FramesConfig(max_photo_side=500)
    meta = json.loads(frames.run(folder, tmp_path / "o", cfg).read_text())
    assert {(f["width"], f["height"]) for f in meta["frames"]} == {(500, 375)}
    assert meta["frames"][0]["source_size"] == [1600, 1200]
    # above headfit's own bound: one line naming the file and the size
    monkeypatch.setattr(photos, "MAX_PHOTO_PIXELS", 1_000_000)
    with pytest.raises(InputError, match=r"huge.jpg: 1600x1200 pixels \(2 MP\), more than"):
        photos.read_photo(path)


def test_an_avif_photo_is_read_upright(tmp_path: Path):
    im = Image.fromarray(_upright(3)).transpose(Image.Transpose.ROTATE_90)
    exif = Image.Exif()
    exif[0x0112] = 6
    im.save(tmp_path / "p.avif", exif=exif.tobytes(), quality=95)
    photo = photos.read_photo(tmp_path / "p.avif")
    assert photo.bgr.shape == (320, 240, 3) and photo.orientation == 6
    assert decode_index(photo.bgr) == 3 and photo.bgr[:16, :16].mean() > 200


@pytest.mark.parametrize("suffix", [".png", ".tif"])
def test_16_bit_greyscale_is_scaled_not_clipped(tmp_path: Path, suffix: str):
    ramp = np.linspace(0, 65535, 256).astype(np.uint16)[None, :].repeat(8, axis=0)
    path = tmp_path / f"g16{suffix}"
    Image.fromarray(ramp).save(path)
    with Image.open(path) as im:
        assert im.mode.startswith("I")  # what Pillow's convert("RGB") clips to 0/255
    bgr = photos.read_photo(path).bgr
    assert bgr.dtype == np.uint8 and (bgr[..., 0] == bgr[..., 2]).all()
    assert np.abs(bgr[0, :, 0].astype(int) - np.arange(256)).max() <= 1
    rgb16 = np.zeros((4, 4, 3), np.uint16)
    rgb16[...] = (64000, 30000, 2570)  # BGR as OpenCV writes it
    cv2.imwrite(str(tmp_path / f"rgb16{suffix}"), rgb16)
    got = photos.read_photo(tmp_path / f"rgb16{suffix}").bgr[0, 0].astype(int)
    assert np.abs(got - [249, 117, 10]).max() <= 1  # 16-bit colour: the high byte
    grey8 = tmp_path / "g8.png"
    Image.fromarray(np.full((4, 4), 77, np.uint8)).save(grey8)
    assert (photos.read_photo(grey8).bgr == 77).all()


def test_unreadable_photos_follow_one_rule_in_samples_init_and_frames(tmp_path: Path):
    folder = tmp_path / "livia" / "pass1"
    folder.mkdir(parents=True)
    for i in range(13):
        cv2.imwrite(str(folder / f"IMG_{i:02d}.jpg"), coded_frame(i))
    (folder / "IMG_20.jpg").write_bytes(b"")  # a 0-byte photo (a failed copy)
    good = (folder / "IMG_03.jpg").read_bytes()
    (folder / "IMG_21.jpg").write_bytes(good[: len(good) // 3])  # truncated
    out = tmp_path / "s.tsv"
    r = run_cli("samples", "init", str(tmp_path / "livia"), "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert list(load_samples(out).index) == [("livia", "pass1")]  # still written
    empty = f"{folder / 'IMG_20.jpg'}: not a readable image (empty file)"
    assert f"skipped {empty}" in r.stderr
    assert f"skipped {folder / 'IMG_21.jpg'}: not a readable image" in r.stderr
    proc = run_cli("frames", "--input", str(folder), "--out-dir", str(tmp_path / "o"))
    assert proc.returncode == 0, proc.stderr
    assert f"skipped {empty}" in proc.stderr  # the same words
    meta = json.loads((tmp_path / "o" / "frames.json").read_text())
    assert meta["n_frames"] == 13
    assert [s["file"] for s in meta["skipped"]] == ["IMG_20.jpg", "IMG_21.jpg"]
    # a folder that the bad photos leave short of frames.min_photos is not written
    r = run_cli("samples", "init", str(tmp_path / "livia"), "--out", str(out), "--min-photos", "14")
    assert r.returncode != 0
    assert "only 13 readable photos, fewer than frames.min_photos=14" in r.stderr


@pytest.mark.parametrize("suffix", [".mkv", ".mp4", ".mov"])
def test_a_variable_frame_rate_video_is_counted_from_its_stream(tmp_path: Path, suffix: str):
    video = write_vfr_mkv(tmp_path / f"vfr{suffix}")
    if suffix == ".mkv":  # no frame index: OpenCV counts duration x fps
        assert cv2.VideoCapture(str(video)).get(cv2.CAP_PROP_FRAME_COUNT) > 110
    meta = json.loads(
        frames.run(video, tmp_path / "o", frames.FramesConfig(n_frames=80)).read_text()
    )
    assert meta["total_frames"] == 80 and meta["n_frames"] == 80 and not meta["truncated"]
    t = np.array([f["timestamp_s"] for f in meta["frames"]])
    dt = np.diff(t)
    # 30 fps for the first 40 frames, then 15 fps: the presentation times say so
    assert np.allclose(dt[:39], 1 / 30, atol=2e-3) and np.allclose(dt[40:], 2 / 30, atol=2e-3)
    assert t[0] == 0.0
    # 20 frames of it are taken uniformly in time, one per 0.2 s, not in frame
    # count: 7 from the first 1.33 s at 30 fps (by index: 10 of its 40 frames)
    meta = json.loads(
        frames.run(video, tmp_path / "o20", frames.FramesConfig(n_frames=20)).read_text()
    )
    t = np.array([f["timestamp_s"] for f in meta["frames"]])
    assert meta["n_frames"] == 20 and (t < 40 / 30).sum() == 7
    assert np.abs(np.diff(t) - 0.2).max() <= 1 / 30 + 1e-3  # 4 s / 20, within a frame
    assert len({f["source_index"] for f in meta["frames"]}) == 20


def test_an_hlg_video_is_detected_and_tone_mapped(tmp_path: Path):
    # HLG signal 0.75 is HDR reference white (BT.2408): 0.2785 scene light, 216 nits
    # on a 1000-nit display, 1.06 of 203-nit white, rolled off to 0.946 -> BT.709
    # 248; 0.5 is 51 nits, 0.249 -> 125; 0.25 is 9.4 nits, 0.046 -> 46
    video = write_hdr_clip(tmp_path / "hlg.mp4", "hlg", (0.25, 0.5, 0.75, 0.0))
    cfg = frames.FramesConfig(n_frames=6, min_frames=30)
    meta = json.loads(frames.run(video, tmp_path / "o", cfg).read_text())
    assert meta["hdr"] == {"transfer": "hlg", "pix_fmt": "yuv420p10le", "tone_mapped": True}
    img = cv2.imread(str(tmp_path / "o" / "frames" / meta["frames"][0]["file"]))
    assert img.shape[:2] == (64, 128)
    levels = [int(np.median(img[10:40, 32 * k + 8 : 32 * k + 24])) for k in range(4)]
    assert levels[3] <= 2
    assert abs(levels[0] - 46) <= 4 and abs(levels[1] - 125) <= 4 and abs(levels[2] - 248) <= 4
    assert (np.abs(img[20, 40].astype(int) - img[20, 40].mean()) <= 2).all()  # grey stays grey
    # PQ: 58% is 203 nits (reference white) -> 1.0 -> 0.926 -> 245
    pq = write_hdr_clip(tmp_path / "pq.mkv", "pq", (0.58, 0.3))
    meta = json.loads(frames.run(pq, tmp_path / "p", cfg).read_text())
    assert meta["hdr"]["transfer"] == "pq"
    img = cv2.imread(str(tmp_path / "p" / "frames" / meta["frames"][0]["file"]))
    assert abs(int(np.median(img[10:40, :64])) - 245) <= 4
    # an SDR video is left to OpenCV's decoder
    sdr = write_vfr_mkv(tmp_path / "sdr.mkv")
    assert json.loads(frames.run(sdr, tmp_path / "s", cfg).read_text())["hdr"] is None


def _label_masks(tmp_path: Path) -> dict[str, Path]:
    head = np.zeros((30, 20), np.uint8)
    head[5:20, 4:16] = 1
    out = {}
    out["label"] = tmp_path / "a_mask.png"
    Image.fromarray(head).save(out["label"])  # 0/1: looks black
    voc = Image.fromarray(head, mode="L").convert("P")
    voc.putpalette([0, 0, 0, 128, 0, 0] + [0] * 762)
    out["palette"] = tmp_path / "b_mask.png"
    voc.save(out["palette"])
    rgba = np.zeros((30, 20, 4), np.uint8)
    rgba[..., :3] = 180  # the cut-out's colours everywhere; alpha marks the head
    rgba[..., 3] = head * 255
    out["alpha"] = tmp_path / "C_MASK.PNG"
    Image.fromarray(rgba, "RGBA").save(out["alpha"])
    return out


@pytest.mark.parametrize("kind", ["label", "palette", "alpha"])
def test_masks_in_every_common_form(tmp_path: Path, kind: str):
    paths = _label_masks(tmp_path)
    stem = {"label": "a", "palette": "b", "alpha": "c"}[kind]
    found = find_mask(tmp_path, f"{stem}.jpg")  # C_MASK.PNG for c.jpg: case ignored
    assert found == paths[kind]
    frame = {"width": 20, "height": 30, "exif_orientation": 1, "source_size": [20, 30]}
    m = load_mask(found, frame)
    assert m.sum() == 15 * 12 and m[5:20, 4:16].all()


def _frame(w: int, h: int, orientation: int) -> dict:
    return {"width": w, "height": h, "exif_orientation": orientation, "source_size": [w, h]}


def test_mask_orientation_where_the_size_cannot_tell(tmp_path: Path):
    mark = np.zeros((30, 20), np.uint8)
    mark[:5, :4] = 255  # top-left of the upright photo
    # orientation 3: stored and upright have one shape; a mask drawn upright
    Image.fromarray(mark).save(tmp_path / "u_mask.png")
    with pytest.raises(InputError, match="u_mask.png: its photo has EXIF orientation 3"):
        load_mask(tmp_path / "u_mask.png", _frame(20, 30, 3))
    assert load_mask(tmp_path / "u_mask.png", _frame(20, 30, 3), "upright")[:5, :4].all()
    stored = load_mask(tmp_path / "u_mask.png", _frame(20, 30, 3), "stored")
    assert stored[-5:, -4:].all() and not stored[:5, :4].any()  # turned 180 degrees
    # a square photo with orientation 6: the same refusal, then as told
    sq = np.zeros((20, 20), np.uint8)
    sq[:5, :4] = 255
    Image.fromarray(sq).save(tmp_path / "s_mask.png")
    with pytest.raises(InputError, match="masks_orientation"):
        load_mask(tmp_path / "s_mask.png", _frame(20, 20, 6))
    turned = load_mask(tmp_path / "s_mask.png", _frame(20, 20, 6), "stored")
    assert turned[:4, -5:].all()  # stored top-left is upright top-right under EXIF 6
    # the sheet's column is checked
    photos_dir = tmp_path / "ph"
    photos_dir.mkdir()
    sheet = tmp_path / "s.tsv"
    sheet.write_text(f"subject\tvideo\tpath\tmasks_orientation\nx\tv\t{photos_dir}\tsideways\n")
    with pytest.raises(ConfigError, match="masks_orientation 'sideways'"):
        load_samples(sheet)


def test_a_negative_max_photo_side_is_refused():
    with pytest.raises(ConfigError, match="max_photo_side"):
        frames.FramesConfig(max_photo_side=-1)


def test_constant_rate_sampling_is_the_index_sampling():
    for total, n in ((1800, 250), (250, 250), (97, 40), (300, 7)):
        pts = np.arange(total) / 30.0
        assert np.array_equal(
            frames.sample_indices(pts, total, n), frames.uniform_indices(total, n)
        )
    assert np.array_equal(frames.sample_indices(None, 50, 10), frames.uniform_indices(50, 10))
