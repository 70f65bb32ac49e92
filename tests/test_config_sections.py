"""Every section of the config schema against the dataclass its stage reads: the same
keys and the same defaults, so that a key's default is the same whether it comes
from the workflow, from `headfit STAGE` or from Python."""

from __future__ import annotations

import dataclasses
import importlib

import pytest
import yaml
from conftest import ROOT

SECTIONS = {
    "frames": "headfit.capture.frames:FramesConfig",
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
        "seed",
        "session",
        "model",
        "hfov_deg",
        "elevation_mean_deg",
        "elevation_amp_deg",
        "distance_mm",
        "shape_sd",
        "motion_blur",
        "noise_sd",
        "exposure_drift",
        "crf",
        "workers",
        "lidar",
        "lidar_frames",
        "lesion_mm",
        "top_elevation_deg",
    },
}
RENAMED = {"synth": {"azimuth_span": "azimuth_span_deg"}}  # schema key -> field


def _schema() -> dict:
    return yaml.safe_load((ROOT / "workflow/schemas/config.schema.yaml").read_text())


def _fields(ref: str) -> dict:
    module, name = ref.split(":")
    cls = getattr(importlib.import_module(module), name)
    return {f.name: f.default for f in dataclasses.fields(cls)}


def test_every_stage_section_of_the_schema_has_its_dataclass():
    assert set(_schema()["properties"]) - {"samples", "results"} == set(SECTIONS)


@pytest.mark.parametrize("section", sorted(SECTIONS))
def test_a_sections_keys_and_defaults_are_its_dataclass(section: str):
    props = _schema()["properties"][section]["properties"]
    fields = _fields(SECTIONS[section])
    renamed = RENAMED.get(section, {})
    schema = {renamed.get(k, k): v.get("default") for k, v in props.items()}
    want = {k: list(v) if isinstance(v, tuple) else v for k, v in fields.items()}
    want = {k: v for k, v in want.items() if k not in NOT_KEYS.get(section, set())}
    assert schema == want
