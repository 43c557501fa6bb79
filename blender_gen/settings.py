"""Render settings: the engine (Cycles or EEVEE), samples and seeds, colour management and output formats.

Cycles: black world, no bounces but transparent ones, denoising / adaptive sampling /
clamping off, box pixel filter 1 px, sampler seed fixed from (dataset seed, index,
camera's place in the rig).  View transform Standard, dither off: a PNG holds the sRGB
encoding of the linear image clipped at 1.0, an EXR the linear float values.

Blender 4.2 LTS to 5.0: EEVEE is ``BLENDER_EEVEE_NEXT`` before 5.0; the compositor (whose
API moved in 5.0) is not used at all.  The functions take the ``bpy`` module or a scene;
this module does not import bpy.
"""

from __future__ import annotations

from typing import Any

from starnav.config import GenConfig
from starnav.errors import ConfigError

PIXEL_FILTER = ("BOX", 1.0)
"""Cycles pixel filter: a 1-px box, i.e. each pixel integrates its own square, as the reference does."""

EEVEE_FILTER_SIZE = 1.0
"""EEVEE's film filter radius in px (EEVEE has no box filter)."""

TRANSPARENT_BOUNCES = 16
"""Star quads a camera ray may pass through: overlapping stars add up."""

GPU_BACKENDS = ("OPTIX", "CUDA", "HIP", "ONEAPI", "METAL")
"""Cycles GPU backends, in the order ``--device gpu`` tries them."""


def eevee_engine_id(bpy: Any) -> str:
    """EEVEE's engine identifier: ``BLENDER_EEVEE_NEXT`` in 4.2-4.5, ``BLENDER_EEVEE`` otherwise."""
    return "BLENDER_EEVEE_NEXT" if (4, 2, 0) <= tuple(bpy.app.version) < (5, 0, 0) else "BLENDER_EEVEE"


def sampler_seed(dataset_seed: int, index: int, camera: int) -> int:
    """Cycles' noise seed for one image: a function of (dataset seed, global index, camera's place in the rig) only.

    The seed rig's top and bottom are places 0 and 1.
    """
    h = (int(dataset_seed) * 0x9E3779B1 + int(index) * 2 + int(camera)) & 0xFFFFFFFF
    h ^= h >> 16
    h = (h * 0x85EBCA6B) & 0xFFFFFFFF
    h ^= h >> 13
    return int(h & 0x7FFFFFFF)


def film_settings(bpy: Any, scene: Any, engine: str, width: int, height: int) -> None:
    """The engine and the film: ``width`` x ``height`` square pixels, opaque, no dither, no compositor or sequencer."""
    r = scene.render
    r.engine = "CYCLES" if engine == "cycles" else eevee_engine_id(bpy)
    r.resolution_x, r.resolution_y = width, height
    r.resolution_percentage = 100
    r.pixel_aspect_x = r.pixel_aspect_y = 1.0
    r.use_border = False
    r.film_transparent = False
    r.dither_intensity = 0.0
    r.use_compositing = False
    r.use_sequencer = False
    r.use_file_extension = False
    r.use_persistent_data = True
    r.use_motion_blur = False


def colour_management(scene: Any) -> None:
    """sRGB display, Standard view, no look, exposure 0, gamma 1, no curves: PNGs hold the sRGB encoding."""
    scene.display_settings.display_device = "sRGB"
    vs = scene.view_settings
    vs.view_transform = "Standard"
    vs.look = "None"
    vs.exposure = 0.0
    vs.gamma = 1.0
    vs.use_curve_mapping = False


def cycles_settings(bpy: Any, scene: Any, config: GenConfig) -> str | None:
    """Set Cycles up for the configuration; returns the GPU backend and devices with ``--device gpu``, else None."""
    cy = scene.cycles
    cy.samples = config.samples
    cy.use_adaptive_sampling = False
    cy.use_denoising = False
    if hasattr(cy, "use_preview_denoising"):
        cy.use_preview_denoising = False
    cy.sample_clamp_direct = 0.0
    cy.sample_clamp_indirect = 0.0
    cy.use_animated_seed = False
    cy.seed = 0
    cy.pixel_filter_type, cy.filter_width = PIXEL_FILTER
    cy.max_bounces = 0
    for attr in ("diffuse_bounces", "glossy_bounces", "transmission_bounces", "volume_bounces"):
        setattr(cy, attr, 0)
    cy.transparent_max_bounces = TRANSPARENT_BOUNCES
    cy.caustics_reflective = cy.caustics_refractive = False
    cy.film_exposure = 1.0
    if hasattr(cy, "use_light_tree"):
        cy.use_light_tree = False
    cy.device = "CPU"
    gpu_device = None
    if config.device == "gpu":
        gpu_device = enable_gpu(bpy)
        cy.device = "GPU"
    return gpu_device


def enable_gpu(bpy: Any) -> str:
    """Pick the first GPU backend Cycles reports a device for; ConfigError if there is none."""
    prefs = bpy.context.preferences.addons["cycles"].preferences
    seen: list[str] = []
    for backend in GPU_BACKENDS:
        try:
            prefs.compute_device_type = backend
        except TypeError:
            continue  # backend not compiled into this Blender
        prefs.refresh_devices() if hasattr(prefs, "refresh_devices") else prefs.get_devices()
        devices = [d for d in prefs.devices if d.type == backend]
        seen += [f"{d.type}:{d.name}" for d in prefs.devices]
        if devices:
            for d in prefs.devices:
                d.use = d.type == backend
            return f"{backend}: {', '.join(d.name for d in devices)}"
    found = ", ".join(sorted(set(seen))) or "none"
    raise ConfigError(f"--device gpu: Cycles reports no CUDA/OptiX/HIP/oneAPI/Metal device (devices found: {found}); use --device cpu")


def eevee_settings(scene: Any, config: GenConfig) -> None:
    """Set EEVEE up: the configuration's samples, no shadows, ray tracing, GI, AO, bloom or reflections."""
    ee = scene.eevee
    ee.taa_render_samples = config.samples
    for attr, value in (("use_shadows", False), ("use_raytracing", False), ("use_fast_gi", False),
                        ("use_gtao", False), ("use_bloom", False), ("use_ssr", False)):
        if hasattr(ee, attr):
            setattr(ee, attr, value)
    scene.render.filter_size = EEVEE_FILTER_SIZE


def image_settings(scene: Any, ext: str, png16: bool) -> None:
    """Output format of saved renders: ``png`` (RGB, 8 or 16 bit) or ``exr`` (RGB, 32-bit float, ZIP)."""
    s = scene.render.image_settings
    if hasattr(s, "media_type"):
        s.media_type = "IMAGE"
    if ext == "png":
        s.file_format = "PNG"
        s.color_mode = "RGB"
        s.color_depth = "16" if png16 else "8"
        s.compression = 15
    else:
        s.file_format = "OPEN_EXR"
        s.color_mode = "RGB"
        s.color_depth = "32"
        s.exr_codec = "ZIP"
