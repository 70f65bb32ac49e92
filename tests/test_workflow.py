"""The Snakemake workflow: schema validation, dry run, lint, and a real run."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import cv2
import numpy as np
import yaml
from conftest import BIN, ROOT, run_snakemake
from media import decode_index, write_video

from headfit.core.reruns import compare


def _cohort(workdir: Path, n_videos: int = 2, frames: int = 40) -> None:
    rows = ["subject\tvideo\tpath"]
    for i in range(n_videos):
        write_video(workdir / f"v{i}.mp4", n=frames)
        rows.append(f"subj{i}\tsession1\tv{i}.mp4")
    (workdir / "config" / "samples.tsv").write_text("\n".join(rows) + "\n")
    cfg = yaml.safe_load((workdir / "config" / "config.yaml").read_text())
    cfg["frames"]["n_frames"] = 12
    (workdir / "config" / "config.yaml").write_text(yaml.safe_dump(cfg))


def test_dry_run_plans_every_sample(workdir: Path):
    _cohort(workdir)
    proc = run_snakemake(workdir, "-n")
    assert proc.returncode == 0, proc.stderr + proc.stdout
    out = proc.stdout + proc.stderr
    assert "frames        2" in out or "frames 2" in " ".join(out.split())
    assert "compare" not in out  # one video per subject: nothing to compare


def test_a_subject_with_two_visits_is_compared(workdir: Path):
    for i in range(2):
        write_video(workdir / f"v{i}.mp4", n=40)
    rows = ["subject\tvideo\tpath", "subj0\tvisit1\tv0.mp4", "subj0\tvisit2\tv1.mp4"]
    (workdir / "config" / "samples.tsv").write_text("\n".join(rows) + "\n")
    proc = run_snakemake(workdir, "-n", "-p")
    assert proc.returncode == 0, proc.stderr + proc.stdout
    out = " ".join((proc.stdout + proc.stderr).split())
    assert "compare 1" in out and "texture 2" in out
    # the first video of the subject is the reference
    cmd = out[out.index("headfit compare") :]
    assert cmd.index("visit1") < cmd.index("visit2")


def test_config_out_of_range_is_rejected(workdir: Path):
    _cohort(workdir)
    cfg = yaml.safe_load((workdir / "config" / "config.yaml").read_text())
    cfg["frames"]["n_frames"] = 0
    (workdir / "config" / "config.yaml").write_text(yaml.safe_dump(cfg))
    proc = run_snakemake(workdir, "-n")
    assert proc.returncode != 0
    out = proc.stdout + proc.stderr
    assert "n_frames" in out and "minimum" in out, out


def test_config_unknown_key_is_rejected(workdir: Path):
    _cohort(workdir)
    cfg = yaml.safe_load((workdir / "config" / "config.yaml").read_text())
    cfg["frames"]["nframes"] = 10
    (workdir / "config" / "config.yaml").write_text(yaml.safe_dump(cfg))
    proc = run_snakemake(workdir, "-n")
    assert proc.returncode != 0 and "nframes" in proc.stdout + proc.stderr


def test_bad_sample_sheet_stops_the_workflow_naming_the_line(workdir: Path):
    _cohort(workdir)
    sheet = workdir / "config" / "samples.tsv"
    sheet.write_text(sheet.read_text() + "subj0\tsession1\tv1.mp4\n")
    proc = run_snakemake(workdir, "-n")
    assert proc.returncode != 0
    assert "line 4: duplicate sample subj0/session1" in proc.stdout + proc.stderr


def test_lint_is_clean():
    proc = subprocess.run(
        [
            str(BIN / "snakemake"),
            "--lint",
            "--cores",
            "1",
            "--configfile",
            "config/demo/config.yaml",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env={"PATH": f"{BIN}:/usr/bin:/bin"},
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Congratulations, your workflow is in a good condition" in proc.stdout + proc.stderr


def test_the_readme_command_runs_without_the_venv_on_path(workdir: Path):
    """docs/cohorts.md, step 3: `.venv/bin/snakemake --cores 2`
    from the project folder, in a shell whose PATH lacks the venv (nothing
    activated); the sheet and results are this test's (`--config`)."""
    import subprocess

    _cohort(workdir, n_videos=1)
    sheet = workdir / "config/samples.tsv"
    sheet.write_text(sheet.read_text().replace("v0.mp4", str(workdir / "v0.mp4")))
    target = workdir / "results/subj0/session1/frames.json"
    cmd = (
        f"cd {ROOT} && .venv/bin/snakemake --cores 2 --config"
        f" samples={workdir / 'config/samples.tsv'} results={workdir / 'results'} -- {target}"
    )
    assert (ROOT / ".venv/bin/snakemake").exists()
    proc = subprocess.run(
        ["bash", "-c", cmd],
        env={"PATH": "/usr/bin:/bin", "HOME": str(workdir)},
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert json.loads(target.read_text())["n_frames"] == 40  # every frame (n_frames: 80)


def test_run_writes_frames_and_isolates_a_bad_video(workdir: Path):
    _cohort(workdir)
    (workdir / "broken.mp4").write_text("not a video")
    sheet = workdir / "config" / "samples.tsv"
    sheet.write_text(sheet.read_text() + "subj9\tsession1\tbroken.mp4\n")
    targets = [f"results/subj{i}/session1/frames.json" for i in (0, 1, 9)]
    proc = run_snakemake(workdir, "--keep-going", *targets)
    assert proc.returncode != 0  # the broken one fails ...
    for i in range(2):  # ... and the others finish
        meta = json.loads((workdir / f"results/subj{i}/session1/frames.json").read_text())
        assert meta["n_frames"] == 12
        img = cv2.imread(str(workdir / f"results/subj{i}/session1/frames/0003.jpg"))
        assert decode_index(img) == meta["frames"][3]["source_index"]
        assert (workdir / f"results/subj{i}/session1/benchmarks/frames.tsv").exists()
    log = (workdir / "results/subj9/session1/logs/frames.log").read_text()
    assert "broken.mp4: not a readable video" in log
    assert not (workdir / "results/subj9/session1/frames.json").exists()
    assert not (workdir / "results/subj9/session1/frames").exists()


def test_synth_rows_run_through_every_stage(synth_chain: Path):
    workdir = synth_chain
    out = workdir / "results/syn1/s1"
    sfm = json.loads((out / "sfm/summary.json").read_text())
    assert sfm["registered_fraction"] >= 0.9 and "truth" in sfm
    assert (out / "dense/mesh_raw.ply").is_file() and (out / "mesh/G.ply").is_file()
    assert "truth" in json.loads((out / "mesh/summary.json").read_text())
    # masks only for the frames stage 2 fits: the all-pose sample
    sampled = {s["file"] for s in json.loads((out / "fit/allpose.json").read_text())["sampled"]}
    pngs = {p.stem for p in (out / "silhouettes").glob("*.png")}
    assert pngs == {Path(n).stem for n in sampled} and 0 < len(pngs) <= sfm["registered"]
    assert "registered" in (out / "logs/sfm.log").read_text()  # COLMAP's log goes there
    lm = json.loads((workdir / "results/syn1/s1/landmarks.json").read_text())
    assert len(lm["frames"]) == 30 and len(lm["frontal"]) >= 20
    truth = json.loads((workdir / "results/synth/syn1/s1/truth/truth.json").read_text())
    assert truth["config"]["seed"] == 4 and len(truth["frames"]) == 32
    meta = json.loads((workdir / "results/syn1/s1/frames.json").read_text())
    assert meta["total_frames"] == 32 and meta["n_frames"] == 30
    assert (meta["frames"][0]["width"], meta["frames"][0]["height"]) == (800, 450)
    # the fit: a pose for every registered frame, overlays of the sampled ones
    poses = json.loads((out / "fit/poses.json").read_text())["frames"]
    assert len(poses) == sfm["registered"]
    sampled = [n for n, p in poses.items() if p["sampled"]]
    assert len(list((out / "overlays").glob("*.jpg"))) == len(sampled) >= 3
    stage2 = json.loads((out / "fit/stage2.json").read_text())
    assert np.isfinite(stage2["alpha_final"]).all() and stage2["n_scalp_features"] > 0
    # evaluation against the truth, and the cohort's tables
    metrics = json.loads((out / "eval/metrics.json").read_text())
    final = metrics["meshes"]["S_final"]
    # A small, partial capture (60 degrees, a coarse G): the chain is tested here, the
    # accuracy in bench_fit. Scalp features come from 5 frames whose G outlines are
    # 3-16% larger than the true head's; S_final's scalp is about 5 mm from the truth
    # (S_front's 5 mm; 17 mm when stage 2 kept its last iterate, not its best): a
    # broken fit is much further off.
    assert 0 < final["truth"]["scalp_surface_mm"] < 15.0
    assert final["truth"]["landmarks_withheld_rms_px"]["no_jawline"] < 10.0
    table = (workdir / "results/tables/table3_chamfer_G.csv").read_text().splitlines()
    assert table[0] == ",S_mean,S_front,S_final" and len(table) == 3
    assert "Failed videos (0 of 1)" in (workdir / "results/tables/tables.md").read_text()
    # QC fails the 60-degree orbit, and the tables (qc.include=all here) say so
    q = json.loads((out / "qc.json").read_text())
    assert q["verdict"] == "failed" and "azimuth_coverage_deg" in {
        r["figure"] for r in q["reasons"]
    }
    verdicts = (workdir / "results/tables/verdicts.csv").read_text().splitlines()
    assert verdicts[1].startswith("syn1/s1,failed,") and "only part of the orbit" in verdicts[1]
    # the LiDAR recording, rendered by the synth rule, into a Table 4 row
    assert all(m["lidar"]["chamfer_mm"] > 0 for m in metrics["meshes"].values())
    t4 = (workdir / "results/tables/table4_chamfer_lidar.csv").read_text().splitlines()
    assert t4[1].startswith("vertex to vertex,") and "-" not in t4[1].split(",")[1:]
    assert {p.name for p in (out / "plots").glob("*.png")} == {"chamfer.png", "residuals.png"}
    # the texture of S_final and its scalp map
    tex = json.loads((out / "texture/summary.json").read_text())
    assert tex["frames_used"] == -(-sfm["registered"] // 2) and tex["coverage"] > 0.3
    # colours are taken on G where it lies along the texel's normal (this partial
    # capture's G covers the front of the head: 16% of all texels)
    assert tex["on_g_fraction"] > 0.05 and 0 < tex["on_g_offset_mm_median"] < 6.0
    assert (out / "texture/head.obj").is_file() and (out / "texture/scalp_map.png").is_file()
    rep = run_snakemake(workdir, "--report", "results/report.html")
    assert rep.returncode == 0, rep.stdout + rep.stderr
    assert (workdir / "results/report.html").stat().st_size > 100_000


def test_synth_row_with_a_wrong_path_is_rejected(workdir: Path):
    rows = ["subject\tvideo\tpath\tsynth", "syn1\ts1\telsewhere.mp4\tseed=4"]
    (workdir / "config" / "samples.tsv").write_text("\n".join(rows) + "\n")
    proc = run_snakemake(workdir, "-n")
    assert proc.returncode != 0
    assert "its path must be results/synth/syn1/s1/video.mp4" in proc.stdout + proc.stderr


def test_a_failed_video_is_listed_in_the_tables(workdir: Path):
    (workdir / "bad.mp4").write_bytes(b"not a video at all" * 100)
    rows = ["subject\tvideo\tpath", "bad1\tv1\tbad.mp4"]
    (workdir / "config" / "samples.tsv").write_text("\n".join(rows) + "\n")
    proc = run_snakemake(workdir)
    assert proc.returncode != 0
    # the workflow's error handler still builds the tables, naming the failure
    fails = (workdir / "results/tables/failures.csv").read_text()
    assert "bad1/v1" in fails and "frames: headfit frames: error:" in fails
    assert "Failed videos (1 of 1)" in (workdir / "results/tables/tables.md").read_text()


def test_one_broken_video_does_not_stop_the_cohort(tmp_path: Path, synth_chain: Path):
    """A good and a broken video: the good one's jobs go on after the broken one has
    failed, the tables list the broken one with its reason, and the report (built
    from the finished videos, as `make run` does after a failure) carries that table.
    The good video starts from a copy of the chain's run up to its evaluation (the
    copy keeps Snakemake's records), so its last stages run here; their outputs are
    those of the earlier run (identical reruns)."""
    w = tmp_path / "w"
    shutil.copytree(synth_chain, w, symlinks=True)
    for out in ("overlays", "plots", "qc.json", "page"):
        target = w / "results/syn1/s1" / out
        shutil.rmtree(target) if target.is_dir() else target.unlink()
    shutil.rmtree(w / "results/tables")
    (w / "broken.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42" + b"\x00" * 500)
    sheet = w / "config" / "samples.tsv"
    sheet.write_text(sheet.read_text() + "bad1\tv1\tbroken.mp4\t\t\t\n")
    proc = run_snakemake(w, "--profile", str(ROOT / "profiles/default"), "--cores", "1")
    assert proc.returncode != 0
    assert "Job " in proc.stdout + proc.stderr and "qc: syn1/s1" in proc.stdout + proc.stderr
    good = w / "results/syn1/s1"
    for out in ("qc.json", "overlays", "plots", "page/index.html"):
        assert (good / out).exists(), out
    for part in ("overlays", "plots", "page"):  # rerun here: the same
        assert compare(synth_chain / "results/syn1/s1" / part, good / part) == [], part
    fails = (w / "results/tables/failures.csv").read_text().splitlines()
    assert fails[0] == "video,reason" and len(fails) == 2
    assert (
        fails[1].startswith("bad1/v1,frames: headfit frames: error:") and "broken.mp4" in fails[1]
    )
    per_video = (w / "results/tables/table3_chamfer_G_per_video.csv").read_text().splitlines()
    assert len(per_video) == 2 and per_video[1].startswith("syn1/s1,")
    finished = (w / "results/tables/finished_samples.tsv").read_text().splitlines()
    assert [ln.split("\t")[:2] for ln in finished[1:]] == [["syn1", "s1"]]
    rep = run_snakemake(
        w,
        "--report",
        "results/report.html",
        "--config",
        "samples=results/tables/finished_samples.tsv",
    )
    assert rep.returncode == 0, rep.stdout + rep.stderr
    assert "Adding failures.csv" in rep.stdout + rep.stderr
    assert (w / "results/report.html").stat().st_size > 100_000
