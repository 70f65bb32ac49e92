"""Sample-sheet checks: every rejection names the sheet and the line."""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import run_cli

from headfit.capture.samples import load_samples, parse_synth_spec
from headfit.core.errors import ConfigError


def _sheet(tmp_path: Path, rows: list[str], header: str = "subject\tvideo\tpath") -> Path:
    p = tmp_path / "samples.tsv"
    p.write_text("\n".join([header, *rows]) + "\n")
    return p


@pytest.fixture
def videos(tmp_path: Path) -> Path:
    for name in ("a.mp4", "b.mp4"):
        (tmp_path / name).write_bytes(b"x")
    return tmp_path


def test_valid_sheet_loads_with_optional_columns(videos: Path):
    sheet = _sheet(videos, ["# a comment", "s1\tv1\ta.mp4", "", "s1\tv2\tb.mp4"])
    df = load_samples(sheet, base=videos)
    assert list(df.index) == [("s1", "v1"), ("s1", "v2")]
    assert df.loc[("s1", "v2"), "path"] == "b.mp4"
    assert df.loc[("s1", "v1"), "lidar"] == ""  # optional column filled in


def test_duplicate_ids_are_rejected_with_both_lines(videos: Path):
    sheet = _sheet(videos, ["s1\tv1\ta.mp4", "s2\tv1\tb.mp4", "s1\tv1\tb.mp4"])
    with pytest.raises(ConfigError, match=r"line 4: duplicate sample s1/v1 \(first on line 2\)"):
        load_samples(sheet, base=videos)


def test_missing_path_is_rejected(videos: Path):
    sheet = _sheet(videos, ["s1\tv1\ta.mp4", "s1\tv2\tmissing.mp4"])
    with pytest.raises(ConfigError, match=r"line 3: path 'missing.mp4' does not exist"):
        load_samples(sheet, base=videos)


@pytest.mark.parametrize("bad", ["s 1", "../up", "a/b", "-dash", "é"])
def test_unsafe_ids_are_rejected(videos: Path, bad: str):
    sheet = _sheet(videos, [f"{bad}\tv1\ta.mp4"])
    with pytest.raises(ConfigError, match=r"line 2: subject .* unsafe in paths"):
        load_samples(sheet, base=videos)


def test_unknown_and_missing_columns(videos: Path):
    sheet = _sheet(videos, ["s1\tv1\ta.mp4\tx"], header="subject\tvideo\tpath\tcolour")
    with pytest.raises(ConfigError, match=r"unknown columns \['colour'\]"):
        load_samples(sheet, base=videos)
    sheet = _sheet(videos, ["s1\ta.mp4"], header="subject\tpath")
    with pytest.raises(ConfigError, match=r"missing required columns \['video'\]"):
        load_samples(sheet, base=videos)


def test_optional_files_and_reconstruction_are_checked(videos: Path):
    header = "subject\tvideo\tpath\tlidar\treconstruction"
    sheet = _sheet(videos, ["s1\tv1\ta.mp4\tnone.bag\t"], header=header)
    with pytest.raises(ConfigError, match=r"line 2: lidar 'none.bag' does not exist"):
        load_samples(sheet, base=videos)
    sheet = _sheet(videos, ["s1\tv1\ta.mp4\t\tmeshroom"], header=header)
    with pytest.raises(ConfigError, match=r"reconstruction 'meshroom' must be"):
        load_samples(sheet, base=videos)
    (videos / "colmap_model").mkdir()
    sheet = _sheet(videos, ["s1\tv1\ta.mp4\t\tcolmap:colmap_model"], header=header)
    assert load_samples(sheet, base=videos).iloc[0]["reconstruction"] == "colmap:colmap_model"


def test_synth_rows_need_no_existing_video(tmp_path: Path):
    header = "subject\tvideo\tpath\tsynth"
    sheet = _sheet(tmp_path, ["demo1\ts1\tresults/demo/x.mp4\tseed=1;session=1"], header=header)
    assert len(load_samples(sheet, base=tmp_path)) == 1
    sheet = _sheet(tmp_path, ["demo1\ts1\tresults/demo/x.mp4\tsession=1"], header=header)
    with pytest.raises(ConfigError, match="needs a seed"):
        load_samples(sheet, base=tmp_path)
    assert parse_synth_spec("seed=3; session=2") == {"seed": 3, "session": 2}
    assert parse_synth_spec("seed=3;scalp=bald_skin") == {"seed": 3, "scalp": "bald_skin"}
    assert parse_synth_spec("seed=3;sway_mm=5;sway_deg=2.5") == {
        "seed": 3,
        "sway_mm": 5.0,
        "sway_deg": 2.5,
    }
    assert parse_synth_spec("seed=1;hair=short;hair_recede_mm=10") == {
        "seed": 1,
        "hair": "short",
        "hair_recede_mm": 10.0,
    }
    for spec, msg in {
        "seed=3;sway_mm=far": "sway_mm must be a number",
        "seed=3;scalp=shiny": "scalp must be one of textured, bald_skin",
        "seed=3;lighting=2": "unknown key 'lighting'",
        "seed=x": "seed must be an integer",
    }.items():
        with pytest.raises(ConfigError, match=msg):
            parse_synth_spec(spec)


def test_cli_check_reports_the_line(videos: Path):
    sheet = _sheet(videos, ["s1\tv1\ta.mp4", "s1\tv1\ta.mp4"])
    proc = run_cli("samples", str(sheet), "--base", str(videos))
    assert proc.returncode == 2
    assert f"{sheet}, line 3: duplicate sample s1/v1" in proc.stderr


def test_reference_to_another_sample_is_checked(videos: Path):
    h = "subject\tvideo\tpath\treference"
    ok = _sheet(videos, ["s1\tv1\ta.mp4\t", "s1\tv2\tb.mp4\tsample:s1/v1"], header=h)
    assert load_samples(ok, base=videos).loc[("s1", "v2"), "reference"] == "sample:s1/v1"
    cases = {
        "sample:s9/v1": "names no sample of the sheet",
        "sample:s1/v2": "names the sample itself",
    }
    for ref, why in cases.items():
        sheet = _sheet(videos, ["s1\tv1\ta.mp4\t", f"s1\tv2\tb.mp4\t{ref}"], header=h)
        with pytest.raises(ConfigError, match=rf"line 3: reference '{ref}' {why}"):
            load_samples(sheet, base=videos)
    chain = _sheet(
        videos,
        ["s1\tv1\ta.mp4\t", "s1\tv2\tb.mp4\tsample:s1/v1", "s1\tv3\tb.mp4\tsample:s1/v2"],
        header=h,
    )
    with pytest.raises(ConfigError, match="line 4: .* is itself fitted from a reference"):
        load_samples(chain, base=videos)


# -- headfit samples init ---------------------------------------------------------------
def _photos(folder: Path, names: list[str]) -> None:
    import cv2
    import numpy as np

    folder.mkdir(parents=True)
    for n in names:
        cv2.imwrite(str(folder / n), np.full((40, 60, 3), 128, np.uint8))


def test_samples_init_reads_the_folder_layout(tmp_path: Path):
    from media import write_video

    root = tmp_path / "cohort"
    _photos(root / "p01" / "visit1", ["a.jpg", "b.jpg"])
    (root / "p02").mkdir()
    write_video(root / "p01" / "visit2.mp4", n=5)
    write_video(root / "p02" / "visit1.mov", n=5)
    _photos(root / "p03" / "bad name", ["a.jpg"])
    (root / "p03" / "notes.txt").write_text("x")
    (root / "p04").mkdir()
    (root / "p02" / "broken.mp4").write_bytes(b"\x00" * 100)
    _photos(root / "p01" / "masks", ["a_mask.png"])
    out = tmp_path / "sheet.tsv"
    r = run_cli("samples", "init", str(root), "--out", str(out), "--min-photos", "1")
    assert r.returncode == 0, r.stderr
    lines = out.read_text().splitlines()
    assert lines[0] == "subject\tvideo\tpath\tmasks"
    assert lines[1:] == [
        f"p01\tvisit1\t{root / 'p01/visit1'}\t{root / 'p01/masks'}",
        f"p01\tvisit2\t{root / 'p01/visit2.mp4'}\t",
        f"p02\tvisit1\t{root / 'p02/visit1.mov'}\t",
    ]
    err = r.stderr
    assert f"skipped {root / 'p02/broken.mp4'}: not a readable video" in err
    assert f"skipped {root / 'p03/bad name'}: 'bad name' cannot be a video id" in err
    assert f"skipped {root / 'p03/notes.txt'}: not a video or a folder of photos" in err
    assert f"skipped {root / 'p04'}: no videos or photo folders in it" in err
    assert "3 samples, 2 subjects" in r.stdout
    assert len(load_samples(out)) == 3


def test_samples_init_names_the_subject_after_a_folder_of_captures(tmp_path: Path):
    """The Livia layout: photo folders (passes) directly in the subject's folder."""
    root = tmp_path / "livia"
    _photos(root / "pass1", ["IMG_1.JPG", "IMG_2.JPG"])
    _photos(root / "pass2", ["IMG_3.JPG"])
    (root / "pass2" / "IMG_4.JPG").write_bytes(b"not a jpeg")
    out = tmp_path / "s.tsv"
    r = run_cli("samples", "init", str(root), "--out", str(out), "--min-photos", "1")
    assert r.returncode == 0, r.stderr
    rows = [ln.split("\t")[:2] for ln in out.read_text().splitlines()[1:]]
    assert rows == [["livia", "pass1"], ["livia", "pass2"]]
    assert f"skipped {root / 'pass2/IMG_4.JPG'}: not a readable image" in r.stderr


def test_samples_init_on_an_empty_folder_is_an_error(tmp_path: Path):
    (tmp_path / "empty").mkdir()
    r = run_cli("samples", "init", str(tmp_path / "empty"), "--out", str(tmp_path / "s.tsv"))
    assert r.returncode != 0
    assert "empty: no videos or photo folders found" in r.stderr
    assert not (tmp_path / "s.tsv").exists()
