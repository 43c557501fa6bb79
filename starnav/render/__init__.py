"""Rendering: PSF primitives, the reference renderer, drawing bodies, the engine registry and synthetic photographs."""
