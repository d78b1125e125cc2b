"""The simulator: car dynamics, tracks, the pymunk world, lidar, camera, laps.

May import: numpy, scipy, shapely, numba, pymunk, PIL, `racelab.paths` and itself. Never
Gymnasium, torch, or any other racelab layer (tests/test_layers.py checks).
"""
