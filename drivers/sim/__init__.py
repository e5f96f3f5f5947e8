"""Simulated hardware: the pybullet world, generated objects and scenes, the RGB-D
camera, and device emulators that speak the real wire protocols.

- ``plants``: the seam between emulators and physics (joint chains, jaws).
Only ``drivers.sim`` itself, tests and the synthetic-data generator import this package.
"""
