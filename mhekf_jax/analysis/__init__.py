"""Built on the filter: hindsight smoothing, gradient fitting, parameter sweeps, many queries
in one call, and appearance embeddings (`smooth`, `fit`, `sweep`, `multi`, `appearance`)."""
