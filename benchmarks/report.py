"""Write docs/benchmarks.md from the benchmark records (`results/bench/*.json`).

Every figure on that page comes from a record written by one of the
`benchmarks/bench_*.py` scripts (`make bench` runs them, then this): the page says
which script measured it, when, at which commit and on how many CPUs, so a figure
of superseded code shows as such instead of standing in prose. A stage without a
record keeps its section from the page as it stands (which names the commit that
measured it), so a machine that ran some benchmarks only rewrites theirs;
`--drop-missing` lists such stages as not measured instead.
"""

from __future__ import annotations

import argparse
import json
import math
import re
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]

# The page's order: the pipeline's, then the whole-workflow and real-photo runs.
ORDER = (
    "frames",
    "synth",
    "model",
    "landmarks",
    "recon",
    "fit",
    "ablation",
    "texture",
    "crown",
    "sway",
    "hair",
    "scalp",
    "pipeline",
    "pipeline_500",
    "bald",
    "real",
    "real_heic",
    "real_heic_lossless",
    "real_jpeg_q95",
    "compare",
)
WHAT = {
    "frames": "frame sampling: 250 of the 1800 frames of a 60 s 1080p30 H.264 video",
    "synth": "the synthesiser: 250 frames at 1080p rendered and encoded",
    "model": "the open head model: its landmarks against dlib's on 100 renders",
    "landmarks": "landmarks on 250 synthetic frames at 1080p (seed 1)",
    "recon": "SfM, depth maps and mesh on 250 synthetic frames at 1080p (seed 1)",
    "fit": "stage 1, sampling and stage 2 on five synthetic subjects",
    "ablation": "the fit's design choices, one switch at a time, on the fit's subjects",
    "texture": "the scalp texture and the visit comparison on synthetic subjects",
    "pipeline": "the whole workflow, `frames` to `tables`, on one synthetic video",
    "pipeline_500": "the same workflow on the same head at 500 frames (cost against length)",
    "bald": "the whole workflow on low-texture bald-skin subjects (G's top, the scalp's error)",
    "real": "both Livia photo passes through the workflow (real-capture defaults)",
    "real_heic": "both Livia photo passes converted to HEIC (quality 90), the same workflow",
    "real_heic_lossless": "both Livia photo passes stored as lossless HEIC (the same pixels)",
    "real_jpeg_q95": "both Livia photo passes re-encoded as JPEG (quality 95): a noise control",
    "crown": "an eye-level orbit against the same orbit and a pass over the top of the head",
    "compare": "today's code against a baseline commit's, on the same inputs",
    "sway": "a sitter who sways 3, 5 and 15 mm against the still twin (seed 1)",
    "hair": "the same subject with four hair styles against its bald twin (seed 1)",
    "scalp": "hair coverage per scalp zone on the hair styles, against the true hair mask",
}
SCRIPT = {  # records written by another stage's script
    "pipeline_500": "pipeline",
    "real_heic": "real",
    "real_heic_lossless": "real",
    "real_jpeg_q95": "real",
}
SKIP = {"stage", "machine", "commit", "date", "meets_target", "table"}


def flatten(record: dict[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    """(dotted key, value) of every scalar in `record`; a list of scalars is one row."""
    rows: list[tuple[str, Any]] = []
    for key in sorted(record):
        if not prefix and key in SKIP:
            continue
        value = record[key]
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            rows += flatten(value, f"{name}.")
        elif isinstance(value, list) and all(not isinstance(v, (dict, list)) for v in value):
            rows.append((name, ", ".join(fmt(v) for v in value) if value else "none"))
        elif isinstance(value, list):
            for i, item in enumerate(value):
                rows += flatten(item, f"{name}[{i}].") if isinstance(item, dict) else []
        else:
            rows.append((name, value))
    return rows


def fmt(value: Any) -> str:
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        if math.isnan(value):
            return "n/a"
        return f"{value:.4g}" if abs(value) < 1e5 else f"{value:.0f}"
    if value is None:
        return "n/a"
    return str(value).replace("|", "\\|").replace("\n", " ")


def table(spec: dict[str, Any] | None) -> list[str]:
    """A record's own summary table (`{"columns": [...], "rows": [[...], ...]}`),
    shown before its flat list of figures."""
    if not spec:
        return []
    cols = spec["columns"]
    lines = ["| " + " | ".join(cols) + " |", "|" + " --- |" * len(cols)]
    for row in spec["rows"]:
        if len(row) != len(cols):
            raise SystemExit(f"table row {row} has {len(row)} cells for {len(cols)} columns")
        lines.append("| " + " | ".join(fmt(v) for v in row) + " |")
    return [*lines, ""]


def section(stage: str, record: dict[str, Any] | None) -> list[str]:
    title = f"## {stage}: {WHAT[stage]}" if stage in WHAT else f"## {stage}"
    name = "bald" if stage.startswith("bald_") else SCRIPT.get(stage, stage)  # --set runs
    script = f"`benchmarks/bench_{name}.py`"
    if record is None:
        return [title, "", f"Not measured: no `results/bench/{stage}.json` ({script}).", ""]
    machine = record.get("machine", {})
    where = ", ".join(
        x
        for x in (
            f"at commit {record['commit']}" if record.get("commit") else "",
            f"on {record['date']}" if record.get("date") else "",
            f"{machine.get('cpus', '?')} CPUs, Python {machine.get('python', '?')}",
            f"reference job {machine['reference_seconds']} s"
            if "reference_seconds" in machine
            else "",
            f"load average {machine['load_avg_1min']} when written"
            if "load_avg_1min" in machine
            else "",
        )
        if x
    )
    if "meets_target" not in record:
        verdict = "no verdict against its target in the record"
    elif record["meets_target"] is None:
        verdict = "a comparison, without a target"
    else:
        verdict = "meets its target" if record["meets_target"] else "misses its target"
    lines = [title, "", f"{script}, {where}: **{verdict}**.", ""]
    lines += table(record.get("table"))
    lines += ["| figure | value |", "| --- | --- |"]
    lines += [f"| `{k}` | {fmt(v)} |" for k, v in flatten(record)]
    return [*lines, ""]


COHORT = "(cohort tables)"
COHORT_HEADING = "## The benchmark cohort"


def existing_sections(page: Path) -> dict[str, list[str]]:
    """The stage sections of a benchmarks page as it stands: stage -> its lines."""
    if not page.is_file():
        return {}
    out: dict[str, list[str]] = {}
    current = None
    for line in page.read_text().splitlines():
        if line.startswith("## "):
            name = line[3:].split(":", 1)[0].strip()
            if line.startswith(COHORT_HEADING):
                current = COHORT
            else:
                current = name if ":" in line else None
            if current:
                out[current] = []
        if current:
            out[current].append(line)
    for lines in out.values():
        while lines and not lines[-1].strip():
            lines.pop()
        lines.append("")
    return out


def render(
    bench: Path, cohort_tables: Path | None = None, keep: dict[str, list[str]] | None = None
) -> str:
    records = {}
    for path in sorted(bench.glob("*.json")):
        try:
            rec = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise SystemExit(f"{path}: not a benchmark record ({exc})") from exc
        records[rec.get("stage", path.stem)] = rec
    keep = keep or {}
    stages = [*ORDER, *sorted((set(records) | set(keep)) - set(ORDER) - {COHORT})]
    out = [
        "# Benchmarks",
        "",
        "Written by `benchmarks/report.py` from `results/bench/*.json` (`make bench` runs",
        "every `benchmarks/bench_*.py` and then the report); do not edit by hand. Each",
        "section names the script, the commit and the machine that measured it; the",
        "targets are the issues'. Seconds are wall time; `peak_mb` is the largest",
        "resident memory of the command and its children. The same machine runs at",
        "different speeds on different days, so each record also times a fixed job in",
        "plain Python (`reference job`) and the load average as it was written (other jobs",
        "on the machine slow a timing down): compare timings together with them.",
        "",
    ]
    for stage in stages:
        if stage not in records and stage in keep:
            out += keep[stage]
        else:
            out += section(stage, records.get(stage))
    if cohort_tables is not None and cohort_tables.is_file():
        shown = (
            cohort_tables.relative_to(ROOT) if cohort_tables.is_relative_to(ROOT) else cohort_tables
        )
        out += [
            f"{COHORT_HEADING} (`make bench-cohort`)",
            "",
            f"From `{shown}`:",
            "",
            # its headings go two levels down, under this section's
            re.sub(r"^(#+) ", r"##\1 ", cohort_tables.read_text().rstrip(), flags=re.M),
            "",
        ]
    elif COHORT in keep:
        out += keep[COHORT]
    return "\n".join(out).rstrip() + "\n"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--bench", type=Path, default=ROOT / "results" / "bench")
    p.add_argument(
        "--cohort-tables",
        type=Path,
        default=ROOT / "results" / "bench_cohort" / "tables" / "tables.md",
    )
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "benchmarks.md")
    p.add_argument(
        "--drop-missing",
        action="store_true",
        help="list stages without a record as not measured (default: keep their section)",
    )
    args = p.parse_args()
    keep = {} if args.drop_missing else existing_sections(args.out)
    text = render(args.bench, args.cohort_tables, keep)
    tmp = args.out.with_name(f".{args.out.name}.tmp")
    tmp.write_text(text)
    tmp.replace(args.out)
    print(f"wrote {args.out} from {len(list(args.bench.glob('*.json')))} records")


if __name__ == "__main__":
    main()
