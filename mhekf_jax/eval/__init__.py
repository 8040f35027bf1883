"""Scoring tracks: OTB success/precision metrics in JAX (`metrics`), the baselines the
filter is compared with (`baselines`), and multi-object scores through the field's own
evaluators, TrackEval and py-motmetrics (`mot`, the optional extra ``mot``)."""
