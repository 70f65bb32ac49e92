"""headfit.fit: the two-stage fit (stage 1, all-pose sampling, stage 2), its solver,
scalp features, the subject check, overlays.
"""
