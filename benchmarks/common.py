"""Shared helpers for the benchmark scripts: timing a command and writing its JSON."""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

BIN = Path(sys.executable).parent


def parser(description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--out", type=Path, default=Path("results/bench"), help="folder for the JSON")
    p.add_argument(
        "--cache",
        type=Path,
        default=Path("results/bench/cache"),
        help="inputs generated once and reused",
    )
    return p


def run_timed(cmd: list[str]) -> dict[str, float]:
    """Run `cmd` in a child process; wall seconds and its peak memory in MB (the
    largest sum of resident memory over the child and its own children, sampled
    every 50 ms with psutil, so worker processes count)."""
    import tempfile

    import psutil

    # Output goes to a file, not a pipe: a chatty child (COLMAP logs every image)
    # would fill a pipe nobody reads until it exits, and block forever.
    log = tempfile.TemporaryFile(mode="w+")
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, text=True)
    ps = psutil.Process(proc.pid)
    peak = 0
    while proc.poll() is None:
        try:
            procs = [ps, *ps.children(recursive=True)]
            peak = max(peak, sum(p.memory_info().rss for p in procs))
        except psutil.Error:
            pass
        time.sleep(0.05)
    seconds = time.perf_counter() - t0
    log.seek(0)
    out = log.read()
    log.close()
    if proc.returncode != 0:
        sys.stderr.write(out)
        raise SystemExit(f"benchmark command failed: {' '.join(cmd)}")
    return {"seconds": round(seconds, 3), "peak_mb": round(peak / 2**20, 1)}


def reference_seconds() -> float:
    """Seconds of a fixed job in plain Python (one thread) on this machine now: the
    same machine runs at different speeds on different days (a factor of two was
    seen), so timings are compared together with this figure."""
    t0 = time.perf_counter()
    total = 0
    for i in range(5_000_000):
        total += i % 7
    return round(time.perf_counter() - t0, 3)


def commit(root: Path | None = None) -> str | None:
    """The commit of the checkout at `root` (default: this one), with `+changes`
    when tracked files differ from it (the docs then show the figure as measured
    on uncommitted code); None outside git."""
    root = Path(__file__).resolve().parents[1] if root is None else root
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=root,
            capture_output=True,
            text=True,
        )
    except OSError:
        return None
    if head.returncode != 0:
        return None
    return head.stdout.strip() + ("+changes" if dirty.stdout.strip() else "")


def write(out_dir: Path, stage: str, record: dict[str, Any]) -> Path:
    out_dir.mkdir(parents=True, exist_ok=True)
    record = {
        "stage": stage,
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "reference_seconds": reference_seconds(),
            # other work on the machine as the record is written: a timing taken
            # beside another job reads slower than the code is
            "load_avg_1min": round(os.getloadavg()[0], 2),
        },
        "commit": commit(),
        "date": time.strftime("%Y-%m-%d"),
        **record,
    }
    path = out_dir / f"{stage}.json"
    path.write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
    target = record.get("meets_target")
    verdict = "NO TARGET" if target is None else "PASS" if target else "MISS"
    print(f"{stage}: {json.dumps({k: v for k, v in record.items() if k != 'machine'})}")
    print(f"{stage}: {verdict} -> {path}")
    return path


def run_cases(cases: dict[str, Any], run: Callable[[str, Any], dict]) -> dict[str, dict]:
    """`run(name, spec)` for each named case, in order, each result printed as it
    comes (a benchmark of several captures takes minutes a case)."""
    rec: dict[str, dict] = {}
    for name, spec in cases.items():
        rec[name] = run(name, spec)
        print(f"{name}: {json.dumps(rec[name])}", flush=True)
    return rec


def headfit(*args: str) -> list[str]:
    """The installed `headfit` command with its arguments."""
    return [str(BIN / "headfit"), *args]


def frames_cmd(source: Path, work: Path, n_frames: int) -> list[str]:
    """`headfit frames` sampling `n_frames` from a video or image folder into `work`."""
    return headfit(
        "frames", "--input", str(source), "--out-dir", str(work), "--n-frames", str(n_frames)
    )


def paths(root: Path, **rel: str) -> list[str]:
    """`--name root/rel` for each keyword (`out_dir` gives `--out-dir`): the file
    options of a `headfit` command over one work folder."""
    out = []
    for name, path in rel.items():
        out += [f"--{name.replace('_', '-')}", str(root / path)]
    return out
