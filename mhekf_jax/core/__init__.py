"""The filter itself: pure JAX, no files, no video, no process settings.

Layers, each importing only those above it (docs/DESIGN.md, "Layers"):

- `types` (state, frame and output NamedTuples), `params` (traced `Params`, static
  `FilterConfig`), `detections` (the validated input container of SPEC §1);
- `gaussian` (dense EKF maths), `blocks` (the exact 2x2-block maths of the constant-velocity
  model), `bias_blocks` (the 3x3 blocks of the detector-bias model), `topk` (`lax.top_k`'s
  selection, optionally by the native kernel);
- `models` (motion/measurement models, each owning its covariance layout), `hypotheses`
  (log-weights, pruning and ordering of the hypothesis slots);
- `filter` (`init`, `step`, `run`, `track`).
"""
