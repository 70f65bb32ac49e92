"""headfit.synth: ground-truth videos of synthetic heads."""
