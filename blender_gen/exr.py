"""Linear float EXRs read and written through bpy: the Blender engines' EXR I/O, with no OpenEXR module.

Blender's bundled Python has numpy but not the OpenEXR package, so a Blender engine reads back
its own linear render (the sensor model's input) and writes the sensor's EXR frames (``--exr``)
with Blender's image API.  A float EXR loads as a float buffer in the ``Linear Rec.709`` colour
space, Blender's scene-linear space, so ``Image.pixels`` holds the file's values unchanged (the
same float32 values OpenEXR reads; ``tests/test_blender_python.py`` checks both ways).
``Image.pixels`` holds RGBA rows bottom to top; the arrays here are (H, W, 3) rows top to bottom.

The functions take the ``bpy`` module; this module does not import bpy.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

LINEAR_COLOURSPACE = "Linear Rec.709"
"""Blender's scene-linear colour space (its default for float images): no transform on load or save."""


def read_exr(bpy: Any, path: str | Path) -> np.ndarray:
    """The RGB channels of an OpenEXR file as an (H, W, 3) float32 array, rows top to bottom, read by Blender."""
    image = bpy.data.images.load(os.fspath(path), check_existing=False)
    try:
        if not image.is_float or image.colorspace_settings.name != LINEAR_COLOURSPACE:
            raise ValueError(f"{path}: Blender reads it as {image.colorspace_settings.name!r}"
                             f"{'' if image.is_float else ' bytes'}, not linear float")
        width, height = image.size
        channels = image.channels
        flat = np.empty(width * height * channels, dtype=np.float32)
        image.pixels.foreach_get(flat)
    finally:
        bpy.data.images.remove(image)
    return np.ascontiguousarray(flat.reshape(height, width, channels)[::-1, :, :3])


def write_exr(bpy: Any, path: str | Path, linear_rgb: np.ndarray) -> None:
    """Write an (H, W, 3) linear float image as a ZIP-compressed float32 RGB OpenEXR file, by Blender."""
    rgb = np.asarray(linear_rgb, dtype=np.float32)
    height, width = rgb.shape[:2]
    rgba = np.ones((height, width, 4), dtype=np.float32)
    rgba[..., :3] = rgb[::-1]
    image = bpy.data.images.new("starnav_exr", width, height, alpha=False, float_buffer=True)
    try:
        image.colorspace_settings.name = LINEAR_COLOURSPACE
        image.pixels.foreach_set(rgba.ravel())
        image.filepath_raw = os.fspath(path)
        image.file_format = "OPEN_EXR"
        scene = bpy.context.scene
        settings = scene.render.image_settings
        saved = (settings.file_format, settings.color_mode, settings.color_depth, settings.exr_codec)
        settings.file_format, settings.color_mode, settings.color_depth, settings.exr_codec = "OPEN_EXR", "RGB", "32", "ZIP"
        try:
            image.save_render(os.fspath(path), scene=scene)
        finally:
            settings.file_format, settings.color_mode, settings.color_depth, settings.exr_codec = saved
    finally:
        bpy.data.images.remove(image)
