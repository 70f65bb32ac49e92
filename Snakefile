# headfit: full-head morphable model fitting over a cohort of videos.
# Rules are thin: each calls one `headfit <stage>` subcommand.
import os
import shlex
import sys

from snakemake.utils import min_version

min_version("9.0")

# Every rule calls `headfit`: take it from the environment of the Python that runs
# Snakemake (the venv's bin/), so `.venv/bin/snakemake` works without activating the
# venv, locally and on cluster nodes (which run the same interpreter). Bash's strict
# mode is kept (Snakemake's default prefix).
shell.prefix(
    f'set -euo pipefail; export PATH={shlex.quote(os.path.dirname(sys.executable))}:"$PATH"; '
)


configfile: "config/config.yaml"


report: "workflow/report/workflow.rst"


include: "workflow/rules/common.smk"
include: "workflow/rules/synth.smk"
include: "workflow/rules/frames.smk"
include: "workflow/rules/landmarks.smk"
include: "workflow/rules/recon.smk"
include: "workflow/rules/fit.smk"
include: "workflow/rules/eval.smk"
include: "workflow/rules/texture.smk"


rule all:
    """Every stage of every video in the sample sheet, and the cohort's tables."""
    default_target: True
    input:
        per_video("{results}/{subject}/{video}/overlays"),
        per_video("{results}/{subject}/{video}/plots"),
        per_video("{results}/{subject}/{video}/texture"),
        per_video("{results}/{subject}/{video}/page/index.html"),
        [f"{RESULTS}/{s}/compare" for s in compared_subjects()],
        [f"{RESULTS}/{s}/visits.html" for s in compared_subjects()],
        f"{RESULTS}/tables",
