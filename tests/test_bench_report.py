"""The benchmark page: docs/benchmarks.md is written from the records in
results/bench, every figure with the script, commit and machine that measured it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from conftest import ROOT


def test_the_page_shows_each_record_and_names_what_was_not_measured(tmp_path: Path):
    bench = tmp_path / "bench"
    bench.mkdir()
    frames = {
        "stage": "frames",
        "machine": {"cpus": 2, "python": "3.11.9", "load_avg_1min": 2.31},
        "commit": "abc1234",
        "date": "2026-12-16",
        "seconds": 11.27,
        "peak_mb": 112.4,
        "n_frames": 250,
        "target_seconds": 20.0,
        "meets_target": True,
    }
    real = {
        "stage": "real",
        "machine": {"cpus": 2, "python": "3.11.9"},
        "commit": "abc1234+changes",
        "passes": {"pass1": {"registered": 38, "mask_iou": {"S_final": 0.8213}}},
        "stage1_dropped": [],
        "chamfer_final_mm": 10.79,
        "meets_target": False,
    }
    ablation = {
        "stage": "ablation",
        "table": {"columns": ["variant", "S_final scalp (mm)"], "rows": [["default", 1.2912]]},
        "variants": {"default": {"scalp_surface_mm": 1.2912}},
        "meets_target": None,
    }
    (bench / "frames.json").write_text(json.dumps(frames))
    (bench / "ablation.json").write_text(json.dumps(ablation))
    (bench / "real.json").write_text(json.dumps(real))
    tables = tmp_path / "tables.md"
    tables.write_text("# Verdicts\n\n| video | verdict |\n| --- | --- |\n| a/b | ok |\n")
    out = tmp_path / "benchmarks.md"
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / "report.py"),
            "--bench",
            str(bench),
            "--cohort-tables",
            str(tables),
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr
    page = out.read_text()
    frames_part = page[page.index("## frames") : page.index("## synth")]
    assert "at commit abc1234, on 2026-12-16, 2 CPUs" in frames_part
    assert "load average 2.31 when written" in frames_part
    assert "**meets its target**" in frames_part
    assert "| `seconds` | 11.27 |" in frames_part and "| `n_frames` | 250 |" in frames_part
    assert "`meets_target`" not in page  # said in words, not as a row
    # a comparison has no target, and its own table comes before its figures
    abl = page[page.index("## ablation") : page.index("## texture")]
    assert "**a comparison, without a target**" in abl
    assert "| variant | S_final scalp (mm) |\n| --- | --- |\n| default | 1.291 |" in abl
    assert "| `variants.default.scalp_surface_mm` | 1.291 |" in abl and "`table" not in abl
    real_part = page[page.index("## real") :]
    assert "abc1234+changes" in real_part and "**misses its target**" in real_part
    assert "| `passes.pass1.mask_iou.S_final` | 0.8213 |" in real_part
    assert "| `stage1_dropped` | none |" in real_part
    # a stage without a record says so, and the cohort's tables come last
    assert "Not measured: no `results/bench/recon.json`" in page
    assert page.index("## real") < page.index("## The benchmark cohort")
    assert "### Verdicts" in page and "| a/b | ok |" in page
    assert not list(tmp_path.glob(".*.tmp"))


def test_a_corrupt_record_is_named_and_the_page_is_left_alone(tmp_path: Path):
    bench = tmp_path / "bench"
    bench.mkdir()
    (bench / "frames.json").write_text('{"stage": "frames", "seconds": ')
    out = tmp_path / "benchmarks.md"
    out.write_text("the page before\n")
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "report.py"), "--bench", str(bench)]
        + ["--out", str(out)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode != 0
    assert f"{bench / 'frames.json'}: not a benchmark record" in proc.stderr
    assert out.read_text() == "the page before\n"


def test_a_stage_without_a_record_here_keeps_its_section(tmp_path: Path):
    bench = tmp_path / "bench"
    bench.mkdir()
    out = tmp_path / "benchmarks.md"
    old_recon = (
        "## recon: x\n\n`benchmarks/bench_recon.py`, at commit 1111111: **meets its target**.\n"
    )
    old_cohort = "## The benchmark cohort (`make bench-cohort`)\n\n### Verdicts\n\n| a/b | ok |\n"
    out.write_text("# Benchmarks\n\n" + old_recon + "\n" + old_cohort)
    (bench / "frames.json").write_text(json.dumps({"stage": "frames", "seconds": 9.5}))

    def report(*extra: str) -> str:
        cmd = [sys.executable, str(ROOT / "benchmarks" / "report.py"), "--bench", str(bench)]
        cmd += ["--cohort-tables", str(tmp_path / "none.md"), "--out", str(out), *extra]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
        return out.read_text()

    page = report()
    assert "| `seconds` | 9.5 |" in page  # the record here is written
    assert "at commit 1111111: **meets its target**" in page  # the one measured elsewhere kept
    assert "| a/b | ok |" in page and page.index("## recon") < page.index("## The benchmark")
    assert "Not measured: no `results/bench/synth.json`" in page  # never measured: said so
    page = report("--drop-missing")
    assert "1111111" not in page and "Not measured: no `results/bench/recon.json`" in page
