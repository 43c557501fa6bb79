"""Blender engines for starnav: the bpy scene and the ``make.py`` entry point.

``scene`` (the renderer, :class:`blender_gen.scene.BlenderRenderer`) builds the scene from
``geometry`` (pure numpy), ``materials``, ``points`` (the star mesh), ``bodies`` and ``settings``.
Importing this package registers the ``cycles`` and ``eevee`` engines with
:mod:`starnav.render.engines`; it does not import bpy (``blender_gen.scene`` does, when a
renderer is first built).
"""

from __future__ import annotations

from starnav.render.engines import register_engine

BLENDER_ENGINES = ("cycles", "eevee")

for _name in BLENDER_ENGINES:
    register_engine(_name, "blender_gen.scene:BlenderRenderer")
