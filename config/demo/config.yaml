# The demo cohort's settings, for `make run` (it passes this file with --configfile
# over config/config.yaml): four small synthetic videos, 80 frames at 960x540, so
# the whole workflow runs in minutes on a laptop. They are tuned for those videos,
# not for real captures: your own runs take config/config.yaml's defaults.
samples: config/demo/samples.tsv
results: results

frames:
  n_frames: 80
  min_frames: 30
  max_side: 0
  jpeg_quality: 95
  allow_truncated: false

landmarks:
  detector: hog
  detect_max_side: 960
  upsample: 0
  min_frontal: 6

# The demo cohort's videos are rendered by the workflow itself (`synth` column of
# the sample sheet): small enough for `make run` on a laptop.
synth:
  n_frames: 80
  width: 960
  height: 540
  fps: 30
  azimuth_span: 360
  out_of_span_mm: 3.0
  hair: bald

# Reconstruction (see the README for what each option trades off). The defaults
# suit 250 frames at 1080p; the demo's 80 frames at 960x540 use them as they are.
sfm:
  max_image_size: 1024
  max_num_features: 2048
  overlap: 10
  loop_every: 10
  mapper: incremental
  min_registered_fraction: 0.5

dense:
  backend: auto
  work_max_side: 480
  n_refs: 80  # a depth map per frame: with 30 the seed-1 head's G covered 63% of it (87% with 80)
  min_weight: 1.0  # the demo's 30 sparse maps leave the TSDF thin: keep 1-view surfaces

mesh:
  max_edge_factor: 4.0
  smooth_iterations: 5

fit:
  overlay_max_side: 480  # small strips keep the demo's report light

# The synthetic orbits are at eye level, as the paper's captures: they never see
# the crown from above (qc.json's crown_seen_share is about 0.03). The figure is
# reported, not judged, here; real captures keep the default bound (0.5) and the
# capture guide's pass over the top (docs/capturing.md).
qc:
  min_crown_seen: 0.0
