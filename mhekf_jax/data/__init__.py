"""Sequences to track: seeded synthetic worlds (`synthetic`) and ground-truth readers for OTB,
DAVIS and MOT (`groundtruth`)."""
