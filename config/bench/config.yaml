# headfit benchmark cohort: 5 synthetic subjects x 2 sessions, 250 frames at 1080p
# (see workflow/schemas/config.schema.yaml for every key, its default and its range).
samples: config/bench/samples.tsv
results: results/bench_cohort

frames:
  n_frames: 250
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
  n_frames: 250
  width: 1920
  height: 1080
  fps: 30
  azimuth_span: 360
  out_of_span_mm: 3.0
  hair: bald

# The synthetic orbits are at eye level, as the paper's captures: they never see
# the crown from above (qc.json's crown_seen_share is about 0.03). The figure is
# reported, not judged, here; real captures keep the default bound (0.5) and the
# capture guide's pass over the top (docs/capturing.md).
qc:
  min_crown_seen: 0.0
