"""headfit: full-head 3D morphable model fitting from a single smartphone video.

Implements Mane et al., "Single-Camera 3D Head Fitting for Mixed Reality Clinical
Applications", CVIU 2022. Each pipeline stage is one module with a typed entry point
and a `headfit <stage>` CLI subcommand; the Snakemake workflow only calls those.
"""

__version__ = "0.1.0"
