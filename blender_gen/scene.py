"""The Blender scene: the probe's two cameras and the whole sky as one point cloud.

Geometry (from :mod:`starnav.frames`, nothing re-derived here):

* The camera rig stays at the world origin.  Per sample the star mesh's vertices
  move to ``apparent_direction * RENDER_RADIUS``, the directions coming from
  ``sky.directions_from(pose.position)``.  So every preset (a 1000-unit sphere or
  Hipparcos distances of 1e12 units) renders from one float32-safe geometry.
* Each camera's world matrix has columns ``right, up, -forward`` from
  ``frames.camera_axes`` (Blender cameras look down local -Z with +Y up).

Stars: one mesh with a vertex per star and a per-vertex colour attribute
``star_emit`` (linear RGB times emission strength); a geometry-nodes modifier turns
it into a point cloud of spheres of angular radius ``STAR_RADIUS_PX`` pixels.  A
sphere of angular radius ``k / f`` covers ``pi k^2`` px on the optical axis, so an
emission of ``flux / (pi k^2)`` records a total signal ``flux``.  Off axis a
pinhole maps a solid angle onto ``1 / cos^3`` more pixels, so the strength of
each star is scaled by ``cos^3`` of its angle to the probe's camera axis
(``+-b3 = +-Z``), keeping every star's total signal equal to ``sky.flux``.

Cycles: black world, no bounces, denoising / adaptive sampling / clamping off,
Gaussian pixel filter of a known width, sampler seed fixed from (dataset seed,
index, camera).  View transform Standard, dither off, so a PNG holds the sRGB
encoding of the linear image clipped at 1.0, and the EXR the linear values.

Works with Blender 4.2 LTS to 5.0 (engine names, node-tree API, ``use_nodes``).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from starnav.config import ConfigError, GenConfig
from starnav.dataset import atomic_file
from starnav.frames import CAMERAS, camera_axes, focal_length_px
from starnav.poses import Pose
from starnav.sky import Sky

RENDER_RADIUS = 100.0
"""Distance (Blender units) at which star emitters are placed around the camera rig."""

STAR_RADIUS_PX = 0.5
"""Angular radius of each star emitter, in pixels of the configured camera."""

CYCLES_FILTER_PER_SIGMA = 4.0
"""Cycles' Gaussian pixel filter of width ``w`` px has a standard deviation ``w / 4`` px (measured)."""

GPU_BACKENDS = ("OPTIX", "CUDA", "HIP", "ONEAPI", "METAL")
ATTRIBUTE = "star_emit"
SHOW = "star_show"
PREFIX = "starnav"


def _bpy():
    import bpy  # noqa: PLC0415 - imported only when a Blender engine is asked for

    return bpy


def blender_version() -> str:
    """``"blender X.Y.Z"`` of the running bpy."""
    return f"blender {_bpy().app.version_string}"


def eevee_engine_id(bpy: Any) -> str:
    """EEVEE's engine identifier: ``BLENDER_EEVEE_NEXT`` in 4.2-4.5, ``BLENDER_EEVEE`` otherwise."""
    return "BLENDER_EEVEE_NEXT" if (4, 2, 0) <= tuple(bpy.app.version) < (5, 0, 0) else "BLENDER_EEVEE"


def star_radiance_scale(k_px: float = STAR_RADIUS_PX) -> float:
    """Emission strength per unit of flux for an on-axis emitter whose image has radius ``k_px`` px.

    The recorded signal is radiance times the emitter's image area, ``pi k^2`` px on axis.
    """
    return 1.0 / (math.pi * k_px * k_px)


def sampler_seed(dataset_seed: int, index: int, camera: str) -> int:
    """Cycles' noise seed for one image: a function of (dataset seed, global index, camera) only."""
    h = (int(dataset_seed) * 0x9E3779B1 + int(index) * 2 + CAMERAS.index(camera)) & 0xFFFFFFFF
    h ^= h >> 16
    h = (h * 0x85EBCA6B) & 0xFFFFFFFF
    h ^= h >> 13
    return int(h & 0x7FFFFFFF)


def camera_matrix(yaw_deg: float, camera: str) -> np.ndarray:
    """4x4 world matrix of a Blender camera at the origin: columns right, up, -forward."""
    right, up, fwd = camera_axes(yaw_deg, camera)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2] = right, up, -fwd
    return m


def off_axis_cos(directions: np.ndarray) -> np.ndarray:
    """Cosine of each direction's angle to the nearer camera axis (the cameras look along +-Z)."""
    return np.abs(np.asarray(directions)[:, 2])


class BlenderRenderer:
    """Renders a probe's two cameras with Cycles or EEVEE through bpy; built once per process."""

    def __init__(self, config: GenConfig, sky: Sky):
        if config.engine not in ("cycles", "eevee"):
            raise ConfigError(f"--engine {config.engine}: BlenderRenderer renders cycles or eevee")
        self.config = config
        self.sky = sky
        self.bpy = _bpy()
        self.name = config.engine
        self.version = blender_version()
        self.gpu_device: str | None = None
        self._radiance = star_radiance_scale()
        self._position_key: tuple[float, ...] | None = None
        self._build()

    # ----------------------------------------------------------------- build
    def _build(self) -> None:
        bpy = self.bpy
        bpy.ops.wm.read_factory_settings(use_empty=True)
        scene = bpy.context.scene
        self.scene = scene
        c = self.config
        scene.render.engine = "CYCLES" if c.engine == "cycles" else eevee_engine_id(bpy)
        scene.render.resolution_x = scene.render.resolution_y = c.resolution
        scene.render.resolution_percentage = 100
        scene.render.pixel_aspect_x = scene.render.pixel_aspect_y = 1.0
        scene.render.use_border = False
        scene.render.film_transparent = False
        scene.render.dither_intensity = 0.0
        scene.render.use_compositing = False
        scene.render.use_sequencer = False
        scene.render.use_file_extension = False
        scene.render.use_persistent_data = True
        scene.render.use_motion_blur = False
        self._colour_management(scene)
        self._world(scene)
        material = self._material()
        self.star_object = self._star_object(material)
        self.cameras = {cam: self._camera(cam) for cam in CAMERAS}
        if c.engine == "cycles":
            self._cycles(scene)
        else:
            self._eevee(scene)
        self._image_settings("png")

    def _colour_management(self, scene: Any) -> None:
        scene.display_settings.display_device = "sRGB"
        vs = scene.view_settings
        vs.view_transform = "Standard"
        vs.look = "None"
        vs.exposure = 0.0
        vs.gamma = 1.0
        vs.use_curve_mapping = False

    def _world(self, scene: Any) -> None:
        world = self.bpy.data.worlds.new(f"{PREFIX}_black")
        world.color = (0.0, 0.0, 0.0)
        if world.node_tree is None and hasattr(world, "use_nodes"):
            world.use_nodes = True  # 4.x; a deprecated no-op in 5.0, where the tree always exists
        if world.node_tree is not None:
            for node in world.node_tree.nodes:
                if node.type == "BACKGROUND":
                    node.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
                    node.inputs["Strength"].default_value = 0.0
        scene.world = world

    def _material(self) -> Any:
        bpy = self.bpy
        mat = bpy.data.materials.new(f"{PREFIX}_star")
        if mat.node_tree is None:
            mat.use_nodes = True  # 4.x only: 5.0 materials always have a tree
        tree = mat.node_tree
        tree.nodes.clear()
        attr = tree.nodes.new("ShaderNodeAttribute")
        attr.attribute_type = "GEOMETRY"
        attr.attribute_name = ATTRIBUTE
        emit = tree.nodes.new("ShaderNodeEmission")
        emit.inputs["Strength"].default_value = 1.0
        out = tree.nodes.new("ShaderNodeOutputMaterial")
        tree.links.new(attr.outputs["Color"], emit.inputs["Color"])
        tree.links.new(emit.outputs["Emission"], out.inputs["Surface"])
        if hasattr(mat, "cycles") and hasattr(mat.cycles, "emission_sampling"):
            mat.cycles.emission_sampling = "NONE"  # nothing is lit by stars: no light tree over 8,000 emitters
        return mat

    def _points_node_group(self, material: Any, radius: float) -> Any:
        bpy = self.bpy
        ng = bpy.data.node_groups.new(f"{PREFIX}_points", "GeometryNodeTree")
        ng.interface.new_socket(name="Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
        ng.interface.new_socket(name="Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
        if hasattr(ng, "is_modifier"):
            ng.is_modifier = True
        gin = ng.nodes.new("NodeGroupInput")
        gout = ng.nodes.new("NodeGroupOutput")
        to_points = ng.nodes.new("GeometryNodeMeshToPoints")
        to_points.mode = "VERTICES"
        to_points.inputs["Radius"].default_value = radius
        show = ng.nodes.new("GeometryNodeInputNamedAttribute")
        show.data_type = "BOOLEAN"
        show.inputs["Name"].default_value = SHOW
        ng.links.new(show.outputs["Attribute"], to_points.inputs["Selection"])
        set_mat = ng.nodes.new("GeometryNodeSetMaterial")
        set_mat.inputs["Material"].default_value = material
        ng.links.new(gin.outputs["Geometry"], to_points.inputs["Mesh"])
        ng.links.new(to_points.outputs["Points"], set_mat.inputs["Geometry"])
        ng.links.new(set_mat.outputs["Geometry"], gout.inputs["Geometry"])
        return ng

    def _star_object(self, material: Any) -> Any:
        bpy = self.bpy
        c = self.config
        n = len(self.sky)
        mesh = bpy.data.meshes.new(f"{PREFIX}_stars")
        mesh.vertices.add(n)
        mesh.attributes.new(ATTRIBUTE, "FLOAT_COLOR", "POINT")
        mesh.attributes.new(SHOW, "BOOLEAN", "POINT")
        self.mesh = mesh
        obj = bpy.data.objects.new(f"{PREFIX}_stars", mesh)
        self.scene.collection.objects.link(obj)
        rho = math.atan(STAR_RADIUS_PX / focal_length_px(c.resolution, c.fov_deg))
        self.point_radius = RENDER_RADIUS * math.tan(rho)
        mod = obj.modifiers.new("points", "NODES")
        mod.node_group = self._points_node_group(material, self.point_radius)
        # Stars farther off axis than the image corner plus the PSF's reach are left out of the point cloud.
        f = focal_length_px(c.resolution, c.fov_deg)
        corner = math.atan(math.sqrt(2.0) * (c.resolution / 2.0) / f)
        reach = (6.0 * c.psf_sigma + 2.0 * STAR_RADIUS_PX + 2.0) / f
        self._cull_cos = math.cos(min(corner + reach, math.pi / 2))
        self._emit_base = np.concatenate(
            [self.sky.rgb * (self.sky.flux * self._radiance)[:, None], np.ones((n, 1))], axis=1
        )
        return obj

    def _camera(self, name: str) -> Any:
        bpy = self.bpy
        c = self.config
        cam = bpy.data.cameras.new(f"{PREFIX}_{name}")
        cam.type = "PERSP"
        cam.sensor_fit = "HORIZONTAL"
        cam.lens_unit = "FOV"
        cam.angle = math.radians(c.fov_deg)
        cam.shift_x = cam.shift_y = 0.0
        cam.clip_start = RENDER_RADIUS * 0.01
        cam.clip_end = RENDER_RADIUS * 10.0
        obj = bpy.data.objects.new(f"{PREFIX}_{name}", cam)
        self.scene.collection.objects.link(obj)
        return obj

    def _cycles(self, scene: Any) -> None:
        c = self.config
        cy = scene.cycles
        cy.samples = c.samples
        cy.use_adaptive_sampling = False
        cy.use_denoising = False
        if hasattr(cy, "use_preview_denoising"):
            cy.use_preview_denoising = False
        cy.sample_clamp_direct = 0.0
        cy.sample_clamp_indirect = 0.0
        cy.use_animated_seed = False
        cy.seed = 0
        cy.pixel_filter_type = "GAUSSIAN"
        cy.filter_width = self.filter_width
        cy.max_bounces = 0
        for attr in ("diffuse_bounces", "glossy_bounces", "transmission_bounces", "volume_bounces", "transparent_max_bounces"):
            setattr(cy, attr, 0)
        cy.caustics_reflective = cy.caustics_refractive = False
        cy.film_exposure = 1.0
        if hasattr(cy, "use_light_tree"):
            cy.use_light_tree = False
        cy.device = "CPU"
        if c.device == "gpu":
            self.gpu_device = self._enable_gpu()
            cy.device = "GPU"

    def _enable_gpu(self) -> str:
        """Pick the first GPU backend Cycles reports a device for; ConfigError if there is none."""
        prefs = self.bpy.context.preferences.addons["cycles"].preferences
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

    def _eevee(self, scene: Any) -> None:
        c = self.config
        ee = scene.eevee
        ee.taa_render_samples = c.samples
        for attr, value in (("use_shadows", False), ("use_raytracing", False), ("use_fast_gi", False),
                            ("use_gtao", False), ("use_bloom", False), ("use_ssr", False)):
            if hasattr(ee, attr):
                setattr(ee, attr, value)
        scene.render.filter_size = self.filter_width

    @property
    def filter_width(self) -> float:
        """Pixel filter width (px) such that filter plus emitter match the reference PSF's spread.

        The reference PSF is a Gaussian of sigma ``psf_sigma`` integrated over each pixel
        (variance sigma^2 + 1/12 per axis); a uniform disc of radius k has variance k^2 / 4.
        """
        var = self.config.psf_sigma ** 2 + 1.0 / 12.0 - STAR_RADIUS_PX ** 2 / 4.0
        return float(min(max(CYCLES_FILTER_PER_SIGMA * math.sqrt(max(var, 1e-4)), 0.01), 10.0))

    def _image_settings(self, ext: str) -> None:
        s = self.scene.render.image_settings
        if hasattr(s, "media_type"):
            s.media_type = "IMAGE"
        if ext == "png":
            s.file_format = "PNG"
            s.color_mode = "RGB"
            s.color_depth = "16" if self.config.png16 else "8"
            s.compression = 15
        else:
            s.file_format = "OPEN_EXR"
            s.color_mode = "RGB"
            s.color_depth = "32"
            s.exr_codec = "ZIP"
        self._format = ext

    # ---------------------------------------------------------------- render
    def set_pose(self, pose: Pose) -> None:
        """Move stars to their apparent directions from the pose's position and orient both cameras."""
        key = tuple(float(v) for v in pose.position)
        if key != self._position_key:
            dirs = self.sky.directions_from(pose.position)
            co = (dirs * RENDER_RADIUS).astype(np.float32)
            self.mesh.vertices.foreach_set("co", co.ravel())
            emit = self._emit_base.copy()
            emit[:, :3] *= (off_axis_cos(dirs) ** 3)[:, None]
            self.mesh.attributes[ATTRIBUTE].data.foreach_set("color", emit.astype(np.float32).ravel())
            show = off_axis_cos(dirs) >= self._cull_cos
            self.mesh.attributes[SHOW].data.foreach_set("value", show)
            self.mesh.update()
            self._position_key = key
        from mathutils import Matrix

        for cam, obj in self.cameras.items():
            obj.matrix_world = Matrix(camera_matrix(pose.yaw_deg, cam).tolist())

    def _render_still(self, pose: Pose, camera: str) -> None:
        scene = self.scene
        scene.camera = self.cameras[camera]
        if self.config.engine == "cycles":
            scene.cycles.seed = sampler_seed(self.config.seed, pose.index, camera)
        self.bpy.ops.render.render(write_still=False)

    def _save(self, ext: str, final: Path) -> None:
        if self._format != ext:
            self._image_settings(ext)
        result = self.bpy.data.images["Render Result"]
        with atomic_file(Path(final)) as tmp:
            result.save_render(filepath=os.fspath(tmp), scene=self.scene)

    def render_pair(self, pose: Pose, paths: dict[tuple[str, str], Path]) -> None:
        """Render both cameras of a pose; write each requested (camera, ext) file atomically."""
        self.set_pose(pose)
        for camera in CAMERAS:
            self._render_still(pose, camera)
            for ext in ("png", "exr"):
                if (camera, ext) in paths:
                    self._save(ext, paths[(camera, ext)])
