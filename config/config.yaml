# headfit configuration for the demo cohort (see workflow/schemas/config.schema.yaml
# for every key, its default and its allowed range).
samples: config/samples.tsv
results: results

frames:
  n_frames: 250
  min_frames: 30
  max_side: 0
  jpeg_quality: 95
  allow_truncated: false
