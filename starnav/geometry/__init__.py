"""Geometry: frames, camera models and camera rigs (pure numpy)."""
