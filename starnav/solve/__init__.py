"""Solving: detection, identification, the pose fit, the star tracker and the dataset solver."""
