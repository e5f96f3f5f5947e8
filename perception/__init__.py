"""Perception: detector, training, datasets, metrics, 3-D geometry, calibration, registration."""
