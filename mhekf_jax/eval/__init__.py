"""Scoring tracks: OTB success/precision metrics in JAX (`metrics`) and the baselines the
filter is compared with (`baselines`)."""
