"""Every section of the config has one source for its defaults, its stage's dataclass:
the schema's `default:` entries are written from it (`python -m
headfit.config_sections --write`) and the CLI's options take them."""

from __future__ import annotations

import pytest
import yaml
from conftest import ROOT

from headfit import config_sections as cs


def _schema() -> dict:
    return yaml.safe_load((ROOT / "workflow/schemas/config.schema.yaml").read_text())


def test_every_stage_section_of_the_schema_has_its_dataclass():
    assert set(_schema()["properties"]) - {"samples", "results"} == set(cs.SECTIONS)


def test_the_schema_holds_the_dataclasses_defaults_as_written():
    text = cs.SCHEMA.read_text()
    new, problems = cs.written(text)
    assert problems == [] and new == text, "run: python -m headfit.config_sections --write"


@pytest.mark.parametrize("section", sorted(cs.SECTIONS))
def test_a_sections_keys_and_defaults_are_its_dataclass(section: str):
    props = _schema()["properties"][section]["properties"]
    assert {k: v.get("default") for k, v in props.items()} == cs.defaults(section)


def test_the_writer_fixes_a_default_and_names_a_missing_key():
    text = cs.SCHEMA.read_text()
    changed = text.replace("        default: 250\n", "        default: 99\n", 1)
    new, problems = cs.written(changed)
    assert new == text and problems == []
    gone = text.replace("      jpeg_quality:\n", "      jpeg_q:\n", 1)
    _, problems = cs.written(gone)
    assert "frames.jpeg_q: in the schema, not a field of its dataclass" in problems
    assert "frames.jpeg_quality: a field of its dataclass, missing from the schema" in problems


def test_the_synth_and_frames_commands_take_the_dataclasses_defaults():
    from headfit.capture.frames_config import FramesConfig
    from headfit.cli import build_parser
    from headfit.synth.config import SynthConfig

    args = build_parser().parse_args(["synth", "--out", "x"])
    flags = {  # the command's flag -> the dataclass field
        "seed": "seed", "session": "session", "model": "model", "frames": "n_frames",
        "width": "width", "height": "height", "fps": "fps",
        "azimuth_span": "azimuth_span_deg", "out_of_span": "out_of_span_mm", "hair": "hair",
        "scalp": "scalp", "motion_blur": "motion_blur", "noise": "noise_sd",
        "exposure_drift": "exposure_drift", "workers": "workers", "lidar": "lidar",
        "lesion": "lesion_mm", "top_pass": "top_pass", "top_elevation": "top_elevation_deg",
    }  # fmt: skip
    for flag, field in flags.items():
        assert getattr(args, flag) == getattr(SynthConfig, field), flag
    args = build_parser().parse_args(["frames", "--input", "x", "--out-dir", "y"])
    for key, value in cs.defaults("frames").items():
        assert getattr(args, key) == value == getattr(FramesConfig, key), key
