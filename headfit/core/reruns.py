"""Are two results folders the same? The check behind "same inputs, same outputs".

Every stage is deterministic (seeded, explicit thread counts, sorted JSON keys,
canonically ordered meshes), so two runs of the same cohort and config give
byte-identical files, with these exceptions, which this check knows about:

- JSON records: the wall times (`seconds`, `timings`) and the counts of work a
  resumed run reused (`features_extracted`, `depth_maps_computed`) are dropped, and absolute
  paths under either results folder's parent are compared relative to it (a run
  in another folder names its own inputs).
- Numbers in JSON records are compared exactly by default. `rel_tol` (the CLI's
  `--rel-tol`) allows a relative difference, for runs with other thread counts:
  COLMAP's bundle adjustment and the dense stage sum in parallel, so a different
  `--cores` moves their results at about 1e-8 relative. Meshes, images and tables
  are always compared byte for byte.
- Not compared: logs and Snakemake's benchmark files (wall times), COLMAP's
  `database.db` (SQLite page layout depends on the order of writes, not on their
  content: a resumed run writes the same rows in another order), and RealSense
  recordings (`.db3`/`.bag`: the librealsense recorder stamps every message with
  the wall-clock time; the frames inside are compared by the LiDAR evaluation's
  outputs, which are compared).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

# wall times, and how much of a stage's work this run did itself (a resumed run
# reuses the killed run's features and depth maps)
VOLATILE_KEYS = frozenset({"seconds", "timings", "features_extracted", "depth_maps_computed"})
SKIP_DIRS = frozenset({"logs", "benchmarks", ".snakemake"})
SKIP_SUFFIXES = (".log", ".benchmark.tsv", ".db", ".db3", ".bag", ".html")


@dataclass(frozen=True)
class Difference:
    path: str  # relative to the results folders
    what: str


def _skipped(rel: Path) -> bool:
    if any(part in SKIP_DIRS for part in rel.parts[:-1]):
        return True
    name = rel.name
    # temporaries of a write in progress or of a killed run are not outputs
    return name.endswith(SKIP_SUFFIXES) or (name.startswith(".") and ".tmp" in name)


def files(root: Path) -> list[Path]:
    """The compared files under `root`, relative to it, sorted."""
    return sorted(
        p.relative_to(root)
        for p in root.rglob("*")
        if p.is_file() and not _skipped(p.relative_to(root))
    )


def normalise(record: Any, anchor: str) -> Any:
    """A JSON record without wall times, its paths under `anchor` made relative."""
    if isinstance(record, dict):
        return {k: normalise(v, anchor) for k, v in record.items() if k not in VOLATILE_KEYS}
    if isinstance(record, list):
        return [normalise(v, anchor) for v in record]
    if isinstance(record, str) and anchor and record.startswith(anchor):
        return "<run>" + record[len(anchor) :]
    return record


def same(a: Any, b: Any, rel_tol: float = 0.0) -> bool:
    """Equal JSON values, numbers to within `rel_tol` (relative)."""
    if isinstance(a, float) or isinstance(b, float):
        if isinstance(a, bool) or isinstance(b, bool):
            return a == b
        if not isinstance(a, int | float) or not isinstance(b, int | float):
            return False
        return a == b or math.isclose(a, b, rel_tol=rel_tol, abs_tol=0.0)
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k], rel_tol) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(same(x, y, rel_tol) for x, y in zip(a, b, strict=True))
    return type(a) is type(b) and a == b


def _first_difference(a: Any, b: Any, where: str = "", rel_tol: float = 0.0) -> str:
    if type(a) is not type(b):
        return f"{where or '/'}: {type(a).__name__} vs {type(b).__name__}"
    if isinstance(a, dict):
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                return f"{where}/{k}: only in {'the second' if k not in a else 'the first'}"
            if not same(a[k], b[k], rel_tol):
                return _first_difference(a[k], b[k], f"{where}/{k}", rel_tol)
    if isinstance(a, list):
        if len(a) != len(b):
            return f"{where}: {len(a)} vs {len(b)} items"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            if not same(x, y, rel_tol):
                return _first_difference(x, y, f"{where}/{i}", rel_tol)
    return f"{where or '/'}: {a!r} vs {b!r}"


def compare(a: Path | str, b: Path | str, rel_tol: float = 0.0) -> list[Difference]:
    """Every difference between the results folders `a` and `b` (empty: the same)."""
    a, b = Path(a).resolve(), Path(b).resolve()
    fa, fb = files(a), files(b)
    out = [Difference(str(p), "only in the first") for p in sorted(set(fa) - set(fb))]
    out += [Difference(str(p), "only in the second") for p in sorted(set(fb) - set(fa))]
    anchors = (str(a.parent) + "/", str(b.parent) + "/")
    for rel in sorted(set(fa) & set(fb)):
        pa, pb = a / rel, b / rel
        if pa.suffix == ".json":
            try:
                ja = normalise(json.loads(pa.read_text()), anchors[0])
                jb = normalise(json.loads(pb.read_text()), anchors[1])
            except ValueError as exc:
                out.append(Difference(str(rel), f"not readable JSON ({exc})"))
                continue
            if not same(ja, jb, rel_tol):
                out.append(Difference(str(rel), _first_difference(ja, jb, rel_tol=rel_tol)))
        elif pa.read_bytes() != pb.read_bytes():
            sa, sb = pa.stat().st_size, pb.stat().st_size
            out.append(Difference(str(rel), f"bytes differ ({sa} vs {sb} bytes)"))
    return out
