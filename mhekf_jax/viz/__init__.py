"""Pixels: streaming video and frame-folder I/O (`video`), overlays and trajectory plots
(`render`), and the synthetic demo (`demo`). These modules need OpenCV (the ``video`` extra)."""
