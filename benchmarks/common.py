"""Shared helpers for the benchmark scripts: timing a command and writing its JSON."""

from __future__ import annotations

import argparse
import json
import platform
import resource
import subprocess
import sys
import time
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
    """Run `cmd` in a child process; wall seconds and the child's peak RSS in MB.

    Each benchmark times one command per process, so RUSAGE_CHILDREN's maximum is that
    command's own peak.
    """
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.stderr.write(proc.stdout + proc.stderr)
        raise SystemExit(f"benchmark command failed: {' '.join(cmd)}")
    peak_kb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    return {"seconds": round(seconds, 3), "peak_mb": round(peak_kb / 1024.0, 1)}


def write(out_dir: Path, stage: str, record: dict[str, Any]) -> Path:
    out_dir.mkdir(parents=True, exist_ok=True)
    record = {
        "stage": stage,
        "machine": {"cpus": __import__("os").cpu_count(), "python": platform.python_version()},
        **record,
    }
    path = out_dir / f"{stage}.json"
    path.write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
    verdict = "PASS" if record.get("meets_target") else "MISS"
    print(f"{stage}: {json.dumps({k: v for k, v in record.items() if k != 'machine'})}")
    print(f"{stage}: {verdict} -> {path}")
    return path
