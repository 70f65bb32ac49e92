"""The sample sheet: one row per video of the cohort.

Columns (tab-separated, header required):

- `subject`, `video`: ids; letters, digits, `_`, `-` and `.` only (they become
  folder names). The pair is unique.
- `path`: a video file (mp4/mov/avi/...) or a folder of images.
- optional: `annotations` (anthropometric measurements, JSON), `lidar` (a RealSense
  `.bag`/`.db3`), `ground_truth` (a synthetic truth folder), `reference` (a fitted
  head to reuse: a `fit/` folder or its `stage2.json`, or `sample:SUBJECT/VIDEO`
  for another row of the sheet), `reconstruction` (`compute`, `colmap:PATH` or `meshroom:PATH`),
  `synth` (a `headfit synth` spec such as `seed=1;session=2`: the workflow renders
  the video itself, so `path` and the truth files need not exist yet), `masks` (a
  folder of reference masks of the head, one per photo: the evaluation measures the
  fitted head's silhouette against them; see `headfit.capture.masks`),
  `masks_orientation` (`auto`, `stored` or `upright`: how the masks were drawn).

Relative paths are resolved against the folder the workflow runs in (the project
root). Empty cells mean "not given".
"""

from __future__ import annotations

import re
from pathlib import Path

import pandas as pd

from headfit.core.errors import ConfigError, InputError

REQUIRED = ("subject", "video", "path")
OPTIONAL = (
    "annotations",
    "lidar",
    "ground_truth",
    "reference",
    "reconstruction",
    "synth",
    "masks",
    "masks_orientation",
)
ID_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
RECONSTRUCTION_KINDS = ("colmap", "meshroom")
# `reference` naming another sample of the sheet (its fitted head is reused).
REFERENCE_SAMPLE = "sample:"
# Columns whose files the workflow writes itself for a `synth` row.
SYNTH_PRODUCED = ("path", "annotations", "lidar", "ground_truth")


# Keys of a `synth` spec: integers, but for the scalp's texture (SynthConfig.scalp).
SYNTH_INT_KEYS = ("seed", "session")
SYNTH_FLOAT_KEYS = ("sway_mm", "sway_deg", "hair_recede_mm")
# names the synthesiser checks itself (SynthConfig): the hair style and its colour
SYNTH_NAME_KEYS = ("hair", "hair_colour")
SYNTH_SCALPS = ("textured", "bald_skin")


def parse_synth_spec(spec: str) -> dict[str, int | str]:
    """`seed=1;session=2;scalp=bald_skin` -> {"seed": 1, "session": 2, "scalp":
    "bald_skin"}. seed is required; session, scalp, the sitter's sway (`sway_mm`,
    `sway_deg`, numbers) and the hair (`hair`, `hair_colour`: names; `hair_recede_mm`,
    a number) are optional."""
    out: dict[str, int | str] = {}
    for part in filter(None, (p.strip() for p in spec.split(";"))):
        key, sep, value = (x.strip() for x in part.partition("="))
        if not sep or not key:
            raise ConfigError(f"synth spec {spec!r}: expected key=value pairs separated by ';'")
        if key == "scalp":
            if value not in SYNTH_SCALPS:
                raise ConfigError(
                    f"synth spec {spec!r}: scalp must be one of {', '.join(SYNTH_SCALPS)}"
                )
            out[key] = value
        elif key in SYNTH_NAME_KEYS:
            if not re.fullmatch(r"[a-z_]+", value):
                raise ConfigError(f"synth spec {spec!r}: {key} must be a name such as 'short'")
            out[key] = value
        elif key in SYNTH_FLOAT_KEYS:
            try:
                out[key] = float(value)
            except ValueError:
                raise ConfigError(f"synth spec {spec!r}: {key} must be a number") from None
        elif key in SYNTH_INT_KEYS:
            if not re.fullmatch(r"-?\d+", value):
                raise ConfigError(f"synth spec {spec!r}: {key} must be an integer")
            out[key] = int(value)
        else:
            raise ConfigError(
                f"synth spec {spec!r}: unknown key {key!r} "
                "(known: seed, session, scalp, sway_mm, sway_deg, hair, hair_colour, "
                "hair_recede_mm)"
            )
    if "seed" not in out:
        raise ConfigError(f"synth spec {spec!r}: needs a seed (e.g. seed=1)")
    return out


def _check_row(row: pd.Series, line: int, sheet: Path, base: Path) -> None:
    where = f"{sheet}, line {line}"
    for col in ("subject", "video"):
        value = row[col]
        if not value:
            raise ConfigError(f"{where}: empty {col!r}")
        if not ID_PATTERN.match(value):
            raise ConfigError(
                f"{where}: {col} {value!r} has characters unsafe in paths "
                "(use letters, digits, '_', '-', '.')"
            )
    if not row["path"]:
        raise ConfigError(f"{where}: empty 'path'")
    synth = row.get("synth", "")
    if synth:
        try:
            parse_synth_spec(synth)
        except ConfigError as exc:
            raise ConfigError(f"{where}: {exc}") from exc
    for col in ("path", "annotations", "lidar", "ground_truth", "reference", "masks"):
        value = row.get(col, "")
        if not value or (synth and col in SYNTH_PRODUCED):
            continue
        if col == "reference" and value.startswith(REFERENCE_SAMPLE):
            continue  # another row of the sheet: checked once all rows are read
        if not (base / value).exists():
            raise ConfigError(f"{where}: {col} {value!r} does not exist")
    orient = row.get("masks_orientation", "")
    if orient and orient not in ("auto", "stored", "upright"):
        raise ConfigError(
            f"{where}: masks_orientation {orient!r} must be 'auto', 'stored' or 'upright'"
        )
    recon = row.get("reconstruction", "")
    if recon and recon != "compute":
        kind, sep, target = recon.partition(":")
        if not sep or kind not in RECONSTRUCTION_KINDS or not target:
            raise ConfigError(
                f"{where}: reconstruction {recon!r} must be 'compute', 'colmap:PATH' or "
                "'meshroom:PATH'"
            )
        if not (base / target).exists():
            raise ConfigError(f"{where}: reconstruction path {target!r} does not exist")


def load_samples(sheet: Path | str, base: Path | str | None = None) -> pd.DataFrame:
    """Read and check a sample sheet; the index is `(subject, video)`.

    Raises `ConfigError` naming the sheet and line for duplicate ids, unknown or
    missing columns, unsafe ids and paths that do not exist.
    """
    sheet = Path(sheet)
    base = Path(base) if base is not None else Path.cwd()
    if not sheet.is_file():
        raise InputError(sheet, "sample sheet not found")
    try:
        df = pd.read_csv(
            sheet, sep="\t", dtype=str, keep_default_na=False, comment="#", skip_blank_lines=True
        )
    except (pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise InputError(sheet, f"not a readable tab-separated sample sheet ({exc})") from exc
    df.columns = [c.strip() for c in df.columns]
    missing = [c for c in REQUIRED if c not in df.columns]
    if missing:
        raise ConfigError(f"{sheet}: missing required columns {missing}")
    unknown = [c for c in df.columns if c not in REQUIRED + OPTIONAL]
    if unknown:
        raise ConfigError(
            f"{sheet}: unknown columns {unknown} (known: {list(REQUIRED + OPTIONAL)})"
        )
    if df.empty:
        raise ConfigError(
            f"{sheet}: no samples (one row per video; `headfit samples init DIR --out "
            f"{sheet}` writes a sheet from a folder of captures)"
        )
    for col in OPTIONAL:
        if col not in df.columns:
            df[col] = ""
    df = df.map(lambda v: v.strip() if isinstance(v, str) else v)
    # Line numbers as a person sees them in an editor (header is line 1); comment
    # and blank lines are skipped by the reader, so map data rows back to lines.
    lines = _data_lines(sheet)
    seen: dict[tuple[str, str], int] = {}
    for i, row in df.iterrows():
        line = lines[int(i)] if int(i) < len(lines) else int(i) + 2
        _check_row(row, line, sheet, base)
        key = (row["subject"], row["video"])
        if key in seen:
            raise ConfigError(
                f"{sheet}, line {line}: duplicate sample {key[0]}/{key[1]} "
                f"(first on line {seen[key]})"
            )
        seen[key] = line
    for (subject, video), line in seen.items():
        ref = df.loc[(df["subject"] == subject) & (df["video"] == video), "reference"].iloc[0]
        if not ref.startswith(REFERENCE_SAMPLE):
            continue
        target = tuple(ref[len(REFERENCE_SAMPLE) :].split("/"))
        where = f"{sheet}, line {line}"
        if len(target) != 2 or target not in seen:
            raise ConfigError(f"{where}: reference {ref!r} names no sample of the sheet")
        if target == (subject, video):
            raise ConfigError(f"{where}: reference {ref!r} names the sample itself")
        t_ref = df.loc[(df["subject"] == target[0]) & (df["video"] == target[1]), "reference"]
        if t_ref.iloc[0]:
            raise ConfigError(f"{where}: reference {ref!r} is itself fitted from a reference")
    return df.set_index(["subject", "video"], drop=False)


def _data_lines(sheet: Path) -> list[int]:
    """1-based line numbers of the data rows (after the header, skipping blanks/comments)."""
    out: list[int] = []
    header_seen = False
    for n, text in enumerate(sheet.read_text().splitlines(), start=1):
        stripped = text.strip()
        if not stripped or stripped.startswith("#"):
            continue
        if not header_seen:
            header_seen = True
            continue
        out.append(n)
    return out
