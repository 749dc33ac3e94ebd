"""Unified datasets: LeRobot v3 writer/reader, video I/O, source converters, training pipeline.

See docs/DATASETS.md (conversion) and docs/PIPELINE.md (loading, mixtures, statistics).
Import submodules directly (`innon.datasets.lerobot`, `innon.datasets.video`, ...): this package
imports nothing heavy itself.
"""
