# headfit's configuration for real captures (videos and photo sets of a head).
# Every key not set here takes the default in workflow/schemas/config.schema.yaml,
# which is set for real captures (250 frames of a video, photo sets as shot); the
# workflow checks every key and range at start. Your own settings go in a file of
# yours, given with `--configfile mine.yaml`: its values replace these, key by key,
# and the rest keep these defaults (the demo's settings, config/demo/, are never
# mixed in).
samples: config/samples.tsv  # write it with: headfit samples init DIR --out config/samples.tsv
results: results

# Examples (uncomment to use):
# frames:
#   max_side: 1920        # shrink large photos (DSLR, 24 MP) to this longest side
# qc:
#   include: check        # average the tables over ok and check videos
