"""`headfit tables`: the paper's tables over a cohort, from every `eval/metrics.json`.

Written to `results/tables/` as CSV, Markdown and LaTeX (booktabs), each cell the
mean plus-minus standard deviation over the videos that have the metric, with
columns S_mean, S_front and S_final as in the paper:

- `table1_ratios`: anthropometric ratio errors (%) against the annotations;
- `table2_landmarks`: landmark RMS (px) on the withheld frontal frames;
- `table3_chamfer_G`: scalp Chamfer distance to G (mm, head width 160 mm), and the
  same per video (`table3_chamfer_G_per_video`);
- `table4_chamfer_lidar`: written only when some video has a LiDAR metric;
- `truth`: with synthetic ground truth, the errors in true mm and against the true
  ratios and landmarks;
- `reproducibility`: for subjects with two or more fitted videos, the mean vertex
  displacement between their S_final meshes after a similarity alignment, as a
  percentage of the head width (whole head, face, scalp);
- `scalp_hair`: every finished video's hair coverage per scalp zone (% of the
  zone's decided area, with the share seen squarely), from its texture stage's hair
  map; `scalp_hair_change`: for subjects with two or more such videos, each later
  visit's change per zone against the first, with its bound from the two visits'
  own noise (`headfit.evaluate.coverage`; a star marks a change beyond it), over
  the area both visits decided as the visit comparison (`compare/summary.json`)
  measured it, or over each visit's own decided area where no comparison ran;
- `verdicts`: every sample's QC verdict (`headfit.qc`: ok, check, failed) with its
  reasons; a sample without a metrics.json is `failed` with the error line of its
  logs. A failed video is listed, never silently dropped.
- `excluded`: the videos left out of the tables above by `qc.include` (default: only
  `ok` videos are averaged), each with its verdict and reasons;
- `failures`: every sample of the sheet that stopped (no metrics.json), with the
  error line of its logs.

`summary.json` records every number with the metrics files it came from.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from headfit.core import atomic
from headfit.core.errors import HeadfitError
from headfit.core.geometry import umeyama
from headfit.core.log import get_logger

log = get_logger()
MESHES = ("S_mean", "S_front", "S_final")


def _get(rec: dict[str, Any], path: tuple[str, ...]) -> float | None:
    for key in path:
        if not isinstance(rec, dict) or key not in rec:
            return None
        rec = rec[key]
    return float(rec) if isinstance(rec, (int, float)) else None


def _cell(values: list[float]) -> dict[str, Any]:
    v = np.array(values, dtype=float)
    if not len(v):
        return {"mean": None, "std": None, "n": 0}
    return {
        "mean": float(v.mean()),
        "std": float(v.std(ddof=1)) if len(v) > 1 else 0.0,
        "n": len(v),
    }


def summary_table(
    metrics: dict[str, dict[str, Any]],
    rows: list[tuple[str, tuple[str, ...]]],
    scale: float = 1.0,
) -> dict[str, dict[str, dict[str, Any]]]:
    """row label -> mesh -> {mean, std, n} over the videos, for metric paths under
    `meshes/<mesh>/` (times `scale`)."""
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for label, path in rows:
        out[label] = {}
        for mesh in MESHES:
            vals = [
                scale * v
                for m in metrics.values()
                if (v := _get(m.get("meshes", {}).get(mesh, {}), path)) is not None
            ]
            out[label][mesh] = _cell(vals)
    return out


def _fmt(c: dict[str, Any], latex: bool = False, digits: int = 2) -> str:
    if c["mean"] is None:
        return "-"
    if c["n"] == 1:
        return f"{c['mean']:.{digits}f}"
    pm = r" $\pm$ " if latex else " ± "
    return f"{c['mean']:.{digits}f}{pm}{c['std']:.{digits}f}"


def write_table(
    out_dir: Path, stem: str, header: list[str], rows: list[list[str]], caption: str
) -> str:
    """CSV, Markdown and LaTeX (booktabs) files of one table; returns the Markdown."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    atomic_text(out_dir / f"{stem}.csv", buf.getvalue())
    md = [f"**{caption}**", "", "| " + " | ".join(header) + " |"]
    md.append("|" + "|".join(["---"] * len(header)) + "|")
    md += ["| " + " | ".join(r) + " |" for r in rows]
    markdown = "\n".join(md) + "\n"
    atomic_text(out_dir / f"{stem}.md", markdown)

    def tex(s: str) -> str:
        return s.replace("±", r"$\pm$").replace("_", r"\_").replace("%", r"\%")

    # booktabs through pandas' Styler (its cells and header already escaped)
    cells = pd.DataFrame([[tex(c) for c in r] for r in rows], columns=[tex(h) for h in header])
    latex = cells.style.hide(axis="index").to_latex(
        caption=tex(caption),
        position="t",
        position_float="centering",
        column_format="l" + "c" * (len(header) - 1),
        hrules=True,
    )
    atomic_text(out_dir / f"{stem}.tex", latex)
    return markdown


def atomic_text(path: Path, text: str) -> None:
    with atomic.atomic_file(path, path.suffix) as tmp:
        tmp.write_text(text)


def reproducibility(model, finals: dict[str, np.ndarray]) -> dict[str, float]:
    """Mean vertex displacement (% of head width) between two or more fitted meshes
    of one subject (model space, same topology), each pair after a similarity
    alignment: whole head, face and scalp."""
    from headfit.models.measures import head_measures

    names = sorted(finals)
    out: dict[str, list[float]] = {"head": [], "face": [], "scalp": []}
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            a, b = finals[names[i]], finals[names[j]]
            sim = umeyama(b, a)
            d = np.linalg.norm(sim.apply(b) - a, axis=1)
            width = head_measures(model, a)["breadth_mm"]
            out["head"].append(100.0 * d.mean() / width)
            out["face"].append(100.0 * d[model.regions["face"]].mean() / width)
            out["scalp"].append(100.0 * d[model.regions["scalp_top"]].mean() / width)
    return {k: float(np.mean(v)) for k, v in out.items() if v}


def failure_reason(video_dir: Path) -> str:
    """The first error line of the video's logs (newest log first), or a note."""
    logs = sorted((video_dir / "logs").glob("*.log"), key=lambda p: p.stat().st_mtime, reverse=True)
    for p in logs:
        for line in p.read_text(errors="replace").splitlines():
            if "error:" in line.lower() or "Error" in line:
                return f"{p.stem}: {line.strip()[:300]}"
    return "not finished (no metrics.json and no error in its logs)"


# what `rule all` asks of every video (the report needs all of them)
VIDEO_OUTPUTS = ("eval/metrics.json", "qc.json", "overlays", "plots", "texture", "page/index.html")


def read_verdict(video_dir: Path) -> dict[str, Any]:
    """A finished video's qc.json as {verdict, reasons (text)}; without one (an
    older results folder) the video is `check`, never `ok`."""
    path = video_dir / "qc.json"
    if not path.is_file():
        return {"verdict": "check", "reasons": ["qc.json missing (run the qc rule)"]}
    q = atomic.read_json(path)
    return {"verdict": q["verdict"], "reasons": [r["reason"] for r in q.get("reasons", [])]}


def included(verdict: str, include: str) -> bool:
    """Whether `qc.include` (ok, check or all) takes a video of this verdict."""
    return verdict in INCLUDED_TEXT[include]


VERDICT_ORDER = ("ok", "check", "failed")
INCLUDED_TEXT = {"ok": ("ok",), "check": ("ok", "check"), "all": ("ok", "check", "failed")}
INCLUDED_WORDS = {"ok": "the ok videos", "check": "the ok and check videos", "all": "every video"}


def write_finished_sheet(samples_sheet: Path | str, results: Path, out: Path) -> int:
    """The sample sheet's rows whose every output exists, as a sheet: after a failed
    video, the report is built from it (`make run` does), so it shows the videos that
    finished and, in its tables, the failed ones with their reasons. Only meaningful
    once the run has ended (other videos' jobs may still be writing before)."""
    lines = Path(samples_sheet).read_text().splitlines()
    rows = [ln for ln in lines if ln.strip() and not ln.startswith("#")]
    header = rows[0].split("\t")
    i_s, i_v = header.index("subject"), header.index("video")
    kept = [rows[0]]
    for ln in rows[1:]:
        cells = ln.split("\t")
        video = results / cells[i_s].strip() / cells[i_v].strip()
        if all((video / o).exists() for o in VIDEO_OUTPUTS):
            kept.append(ln)
    atomic_text(out, "\n".join(kept) + "\n")
    return len(kept) - 1


def scalp_tables(
    results: Path,
    finished: dict[str, Any],
    verdicts: dict[str, dict[str, Any]],
    out_dir: Path,
    md: list[str],
    record: dict[str, Any],
) -> None:
    """The hair coverage per zone of every finished video with a hair map, and per
    subject the change between visits (the first visit is the reference)."""
    from headfit.evaluate.coverage import coverage_change
    from headfit.models.zones import ZONES

    zones: dict[str, dict[str, Any]] = {}
    for name in finished:  # the sheet's order
        path = results / name / "texture" / "summary.json"
        if path.is_file():
            z = (atomic.read_json(path).get("scalp_zones") or {}).get("zones")
            if z:
                zones[name] = z
    if not zones:
        return

    def cell(z: dict[str, Any]) -> str:
        if z.get("hair_pct") is None:
            return "-"
        return f"{z['hair_pct']:.0f} ({100 * z['seen_share']:.0f})"

    rows = [[n, verdicts[n]["verdict"]] + [cell(zones[n][z]) for z in ZONES] for n in zones]
    md.append(
        write_table(
            out_dir,
            "scalp_hair",
            ["video", "verdict", *ZONES],
            rows,
            "Hair coverage per scalp zone: % of the zone's decided area (in brackets: % of "
            "the zone seen squarely; -: nothing decided)",
        )
    )
    changes: dict[str, dict[str, Any]] = {}
    by_subject: dict[str, list[str]] = {}
    for n in zones:  # the sheet's order within a subject: the first is the reference
        by_subject.setdefault(n.split("/")[0], []).append(n)

    def fmt(c: dict[str, Any]) -> str:
        if c["change_points"] is None:
            return "-"
        star = "*" if c["beyond_bound"] else ""
        return f"{c['change_points']:+.1f}{star} (±{c['bound_points']:.1f})"

    change_rows = []
    for subject, names in by_subject.items():
        # the visit comparison's figures, over the area both visits decided, where it
        # ran (else each visit's own: they also move with what each visit saw)
        compared = results / subject / "compare" / "summary.json"
        by_visit = {}
        if compared.is_file():
            for v in atomic.read_json(compared).get("visits", []):
                if v.get("hair_by_zone"):
                    by_visit[f"{subject}/{v['visit']}"] = v["hair_by_zone"]
        for later in names[1:]:
            over = "both visits' decided area" if later in by_visit else "each visit's own"
            ch = by_visit.get(later) or coverage_change(zones[names[0]], zones[later])
            changes[later] = {"reference": names[0], "zones": ch, "over": over}
            change_rows.append([later, names[0]] + [fmt(ch[z]) for z in ZONES])
    if change_rows:
        md.append(
            write_table(
                out_dir,
                "scalp_hair_change",
                ["visit", "reference", *ZONES],
                change_rows,
                "Change in hair coverage per zone against the subject's first visit (points; "
                "in brackets the bound from both visits' noise; * beyond it)",
            )
        )
    record["scalp_hair"] = {"videos": zones, "changes": changes}


def run(
    samples_sheet: Path | str,
    results: Path | str,
    out_dir: Path | str,
    print_tables: bool = False,
    finished_sheet: Path | str | None = None,
    include: str = "ok",
) -> dict[str, Any]:
    """The cohort's tables into `out_dir`, averaged over the videos whose QC verdict
    `include` takes (ok, check or all); `finished_sheet` (given by the workflow's
    error handler, when every job has ended) also writes the sheet of finished videos."""
    from headfit.capture.samples import load_samples
    from headfit.core.meshio import read_mesh
    from headfit.models.model import load_model

    results, out_dir = Path(results), Path(out_dir)
    df = load_samples(samples_sheet)
    if include not in ("ok", "check", "all"):
        raise HeadfitError(f"qc.include={include!r}: one of ok, check, all")
    metrics: dict[str, dict[str, Any]] = {}
    failures = []
    verdicts: dict[str, dict[str, Any]] = {}
    excluded: dict[str, dict[str, Any]] = {}
    finished: dict[str, dict[str, Any]] = {}  # every video with metrics, included or not
    for s, v in zip(df["subject"], df["video"], strict=True):
        path = results / s / v / "eval" / "metrics.json"
        name = f"{s}/{v}"
        if path.is_file():
            verdicts[name] = read_verdict(results / s / v)
            finished[name] = atomic.read_json(path)
            if included(verdicts[name]["verdict"], include):
                metrics[name] = finished[name]
            else:
                excluded[name] = verdicts[name]
        else:
            reason = failure_reason(results / s / v)
            failures.append([name, reason])
            verdicts[name] = {"verdict": "failed", "reasons": [reason]}
    if not verdicts:
        raise HeadfitError(f"{samples_sheet}: no samples")
    out_dir.mkdir(parents=True, exist_ok=True)
    header = ["", *MESHES]
    md: list[str] = []
    record: dict[str, Any] = {
        "videos": sorted(metrics),
        "include": include,
        "verdicts": verdicts,
        "excluded": excluded,
        "failures": failures,
        "tables": {},
    }
    counts = {k: sum(r["verdict"] == k for r in verdicts.values()) for k in VERDICT_ORDER}
    md.append(
        write_table(
            out_dir,
            "verdicts",
            ["video", "verdict", "reasons"],
            [[n, r["verdict"], "; ".join(r["reasons"]) or "-"] for n, r in verdicts.items()],
            f"QC verdicts ({counts['ok']} ok, {counts['check']} check, {counts['failed']} "
            f"failed of {len(verdicts)}); the tables below average over "
            f"{INCLUDED_WORDS[include]} with metrics (qc.include={include})",
        )
    )

    def emit(
        stem: str,
        caption: str,
        rows: list[tuple[str, tuple[str, ...]]],
        digits: int = 2,
        scale: float = 1.0,
    ):
        t = summary_table(metrics, rows, scale)
        if all(c["n"] == 0 for r in t.values() for c in r.values()):
            return
        body = [[label] + [_fmt(t[label][m], digits=digits) for m in MESHES] for label in t]
        md.append(write_table(out_dir, stem, header, body, caption))
        record["tables"][stem] = t

    emit(
        "table1_ratios",
        "Table 1: anthropometric ratio errors (%) against the annotations",
        [
            ("portrait height/width", ("ratio_error_pct", "portrait_height_width")),
            ("lateral height/length", ("ratio_error_pct", "lateral_height_length")),
        ],
    )
    emit(
        "table2_landmarks",
        "Table 2: landmark RMS (px) on the withheld frontal frames",
        [
            ("all 68", ("landmarks_withheld_rms_px", "all")),
            ("without jawline", ("landmarks_withheld_rms_px", "no_jawline")),
            ("jawline", ("landmarks_withheld_rms_px", "jawline")),
        ],
    )
    emit(
        "table2_landmarks_iod",
        "Table 2, relative: landmark RMS without the jawline on the withheld frontal frames "
        "(% of each frame's inter-ocular distance)",
        [("without jawline (% IOD)", ("landmarks_withheld_rms_px", "no_jawline_iod"))],
        scale=100.0,
    )
    emit(
        "table3_chamfer_G",
        "Table 3: scalp Chamfer distance to G (mm, head width 160 mm)",
        [
            ("vertex to vertex (paper)", ("chamfer_G_mm",)),
            ("point to surface", ("chamfer_G_surface_mm",)),
        ],
    )
    # per video: every finished video, with its verdict
    per_video = [
        [name, verdicts[name]["verdict"]]
        + [
            f"{x:.2f}"
            if (x := _get(m["meshes"].get(mesh, {}), ("chamfer_G_mm",))) is not None
            else "-"
            for mesh in MESHES
        ]
        for name, m in sorted(finished.items())
    ]
    if per_video:
        md.append(
            write_table(
                out_dir,
                "table3_chamfer_G_per_video",
                ["video", "verdict", *MESHES],
                per_video,
                "Table 3 per video: scalp Chamfer distance to G (mm, head width 160 mm)",
            )
        )
    emit(
        "table4_chamfer_lidar",
        "Table 4: scalp Chamfer distance to the LiDAR surface (mm, head width 160 mm)",
        [
            ("vertex to vertex", ("lidar", "chamfer_mm")),
            ("point to surface", ("lidar", "surface_mm")),
        ],
    )
    emit(
        "silhouette_iou",
        "Silhouette IoU against the reference masks, cut below S_final's chin",
        [("mean over the registered frames", ("mask_iou",))],
        digits=3,
    )
    emit(
        "truth",
        "Against the synthetic ground truth (true mm, true ratios, true landmarks)",
        [
            ("scalp to true surface (mm)", ("truth", "scalp_surface_mm")),
            ("scalp vertex error (mm)", ("truth", "scalp_vertex_error_mm")),
            ("head vertex error (mm)", ("truth", "head_vertex_error_mm")),
            (
                "portrait height/width error (%)",
                ("truth", "ratio_error_pct", "portrait_height_width"),
            ),
            (
                "lateral height/length error (%)",
                ("truth", "ratio_error_pct", "lateral_height_length"),
            ),
            ("withheld landmarks, all 68 (px)", ("truth", "landmarks_withheld_rms_px", "all")),
            (
                "withheld landmarks, no jawline (px)",
                ("truth", "landmarks_withheld_rms_px", "no_jawline"),
            ),
        ],
    )
    # Reproducibility: subjects with two or more fitted videos.
    by_subject: dict[str, dict[str, Path]] = {}
    for name in metrics:
        s, v = name.split("/")
        ply = results / s / v / "fit" / "S_final.ply"
        if ply.is_file():
            by_subject.setdefault(s, {})[v] = ply
    repro_rows, repro = [], {}
    model = None
    for s, vids in sorted(by_subject.items()):
        if len(vids) < 2:
            continue
        model = model or load_model(next(iter(metrics.values())).get("model_spec", "open"))
        r = reproducibility(model, {v: read_mesh(p)[0] for v, p in vids.items()})
        repro[s] = r
        repro_rows.append([s, str(len(vids))] + [f"{r[k]:.2f}" for k in ("head", "face", "scalp")])
    if repro_rows:
        means = {
            k: float(np.mean([r[k] for r in repro.values()])) for k in ("head", "face", "scalp")
        }
        repro_rows.append(["mean", ""] + [f"{means[k]:.2f}" for k in ("head", "face", "scalp")])
        md.append(
            write_table(
                out_dir,
                "reproducibility",
                ["subject", "videos", "head (%)", "face (%)", "scalp (%)"],
                repro_rows,
                "Reproducibility: mean vertex displacement between a subject's S_final "
                "meshes (% of head width)",
            )
        )
        record["reproducibility"] = {"subjects": repro, "mean": means}
    scalp_tables(results, finished, verdicts, out_dir, md, record)
    md.append(
        write_table(
            out_dir,
            "excluded",
            ["video", "verdict", "reasons"],
            [[n, r["verdict"], "; ".join(r["reasons"]) or "-"] for n, r in excluded.items()]
            or [["(none)", "", ""]],
            f"Excluded from the tables by qc.include={include} ({len(excluded)} of "
            f"{len(verdicts)}; the failed videos below stopped before any metric)",
        )
    )
    md.append(
        write_table(
            out_dir,
            "failures",
            ["video", "reason"],
            failures or [["(none)", ""]],
            f"Failed videos ({len(failures)} of {len(df)})",
        )
    )
    atomic.write_json(out_dir / "summary.json", record)
    atomic_text(out_dir / "tables.md", "\n".join(md))
    if finished_sheet is not None:
        write_finished_sheet(samples_sheet, results, Path(finished_sheet))
    if print_tables:
        print("\n".join(md))
    log.info(
        "tables: %d videos in the tables, %d excluded by qc.include=%s, %d failed -> %s",
        len(metrics),
        len(excluded),
        include,
        len(failures),
        out_dir,
    )
    return record
