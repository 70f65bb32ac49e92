"""Where each section of the workflow's config is defined: the dataclass its stage
reads. The dataclasses hold the defaults; `workflow/schemas/config.schema.yaml` holds
each key's type, range and description, and its `default:` entries are written from
the dataclasses (`python -m headfit.config_sections --write`; a test checks them)."""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import re
import sys
from pathlib import Path
from typing import Any

SECTIONS = {
    "frames": "headfit.capture.frames_config:FramesConfig",
    "landmarks": "headfit.faces.landmarks:LandmarksConfig",
    "synth": "headfit.synth.config:SynthConfig",
    "sfm": "headfit.recon.sfm_config:SfmConfig",
    "dense": "headfit.recon.views:DenseConfig",
    "mesh": "headfit.recon.mesh:MeshConfig",
    "silhouettes": "headfit.recon.silhouettes:SilhouetteConfig",
    "fit": "headfit.fit.config:FitConfig",
    "texture": "headfit.texture.config:TextureConfig",
    "compare": "headfit.texture.compare:CompareConfig",
    "qc": "headfit.evaluate.qc:QcConfig",
}
# Fields that are not config keys: the rule's thread budget; for synth, what a sample
# sheet's `synth` cell or the command line sets per video.
NOT_KEYS = {
    "sfm": {"threads"},
    "dense": {"threads"},
    "synth": {
        "seed", "session", "model", "hfov_deg", "elevation_mean_deg", "elevation_amp_deg",
        "distance_mm", "shape_sd", "motion_blur", "noise_sd", "exposure_drift", "crf",
        "workers", "lidar", "lidar_frames", "lesion_mm", "top_elevation_deg", "sway_mm",
        "sway_deg", "hair_colour",
    },
}  # fmt: skip
RENAMED = {"synth": {"azimuth_span": "azimuth_span_deg"}}  # schema key -> field
SCHEMA = Path(__file__).resolve().parents[1] / "workflow" / "schemas" / "config.schema.yaml"


def dataclass_of(section: str) -> type:
    module, name = SECTIONS[section].split(":")
    return getattr(importlib.import_module(module), name)


def defaults(section: str) -> dict[str, Any]:
    """Schema key -> its default, from the section's dataclass (tuples as lists)."""
    fields = {f.name: f.default for f in dataclasses.fields(dataclass_of(section))}
    back = {v: k for k, v in RENAMED.get(section, {}).items()}
    skip = NOT_KEYS.get(section, set())
    return {
        back.get(k, k): list(v) if isinstance(v, tuple) else v
        for k, v in fields.items()
        if k not in skip
    }


def _yaml(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, list):
        return "[" + ", ".join(_yaml(v) for v in value) + "]"
    text = str(value)
    return text if re.fullmatch(r"[A-Za-z_][\w.-]*", text) else f'"{text}"'


def written(text: str) -> tuple[str, list[str]]:
    """The schema's text with every section's `default:` entries set from the
    dataclasses, and what cannot be written (a field the schema lacks, a key the
    dataclass lacks)."""
    lines = text.splitlines(keepends=True)
    problems: list[str] = []
    section = key = None
    seen: dict[str, set[str]] = {s: set() for s in SECTIONS}
    values = {s: defaults(s) for s in SECTIONS}
    for i, line in enumerate(lines):
        m = re.match(r"^  (\w+):\s*$", line)
        if m:
            section, key = m.group(1), None
            continue
        m = re.match(r"^      (\w+):\s*$", line)
        if m and section in SECTIONS:
            key = m.group(1)
            seen[section].add(key)
            if key not in values[section]:
                problems.append(f"{section}.{key}: in the schema, not a field of its dataclass")
            continue
        m = re.match(r"^(        default: )(.*?)(\s*)$", line)
        if m and section in SECTIONS and key in values[section]:
            lines[i] = m.group(1) + _yaml(values[section][key]) + "\n"
    for s in SECTIONS:
        for k in sorted(set(values[s]) - seen[s]):
            problems.append(f"{s}.{k}: a field of its dataclass, missing from the schema")
    return "".join(lines), problems


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--write", action="store_true", help="write the defaults into the schema")
    args = p.parse_args(argv)
    text = SCHEMA.read_text()
    new, problems = written(text)
    for line in problems:
        print(f"{SCHEMA.name}: {line}", file=sys.stderr)
    if args.write and new != text:
        SCHEMA.write_text(new)
        print(f"wrote the defaults into {SCHEMA}")
    elif new != text:
        print(f"{SCHEMA}: defaults differ from the dataclasses (run with --write)")
        return 1
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
