"""The Blender scene: every camera of the probe's rig and the whole sky as one star mesh.

Geometry (all of it from :mod:`starnav.geometry.frames` and :mod:`starnav.geometry.rigs`, nothing re-derived here):

* The cameras stay at the world origin.  Before each camera renders, the star mesh's
  vertices move to ``apparent_direction * RENDER_RADIUS``, the directions coming from
  ``sky.directions_from(pose.position, velocity)`` (the velocity only with
  ``--aberration``); so every preset (a 1000-unit sphere or Hipparcos distances of
  1e12 units) renders from one float32-safe geometry.
* One Blender camera per rig camera (named ``starnav_<camera>``), its world matrix
  with columns ``right, up, -forward`` from ``CameraModel.axes(pose.attitude)``
  (Blender cameras look down local -Z with +Y up).  Its field of view is the rig
  camera's ``hfov`` on the horizontal sensor fit, and ``resolution_x/y`` are set to
  the camera's width and height before it renders: a Blender pinhole with square
  pixels, so its focal length is ``fx`` on both axes.
* A camera that pinhole cannot show exactly (Brown-Conrady distortion, or ``fy != fx``)
  renders with every star moved to the direction whose Blender-pinhole projection is
  the star's true pixel ``CameraModel.project`` would give: ``normalise(x_d right -
  (fy / fx) y_d up + forward)``, ``(x_d, y_d)`` the distorted normalised coordinates.
  Stars behind that camera or beyond the distortion polynomial's valid part are hidden.
  The next camera puts the mesh back (each camera's geometry is rebuilt only when it
  differs from what the mesh holds, so the seed's top and bottom share one).

Stars: one mesh, one vertex per star, with per-vertex attributes ``star_emit``
(linear RGB x peak emission), ``star_radius`` and ``star_show``.  A geometry-nodes
modifier instances a quad facing the origin on every shown vertex and realises
them into one mesh.  The quad's shader emits a Gaussian profile
``exp(-b^2 / 2 s^2)`` cut at ``b = PROFILE_SIGMAS s`` and is otherwise transparent,
so overlapping stars add up.  With ``s`` the camera's PSF sigma in px on axis (its
own ``psf_sigma`` or ``--psf-sigma``) and a 1-px box pixel filter, each pixel
integrates the same Gaussian over its square as the reference renderer does, and a
peak emission ``flux / (2 pi s^2 (1 - e^-K))`` records a total signal of exactly
``sky.flux``.  Off axis a pinhole magnifies a solid angle by ``1 / cos^3``,
``cos`` taken to the boresight of the camera being rendered; shrinking each quad by
``cos^1.5`` keeps its image area, so total signal and mean PSF width stay put (the
PSF gets elongated radially by ``1 / cos``: 1.29 at the corner of a 60 degree
image).  For a moved (distorted) star the cosine is that of its moved direction, so
its image is a round Gaussian of ``s`` px at its distorted pixel, as the
reference's.

Bodies (``--bodies``; docs/blender_bodies.md): every number comes from :mod:`starnav.sky.bodies`
(``body_view``: directions with light time and aberration, magnitudes, angular radii;
``camera_bodies``: which bodies a camera draws, resolved or not, by the reference renderer's rule;
``disc_profile``; ``camera_glare``).  Unresolved bodies are vertices of a second mesh through the
stars' node group and material: Gaussian quads like the stars.  A resolved body is an emissive,
transparent UV sphere (front faces only) whose shader looks the core's PSF-blurred uniform-disc
profile up by the chord from the body's direction, at a surface brightness ``flux cos^3 / integral``
so that its total signal is the body's flux.  The Sun's glare is the core's per-pixel image on a
transparent screen in front of the camera, read in window coordinates.  Without bodies none of
these objects exist and the scene is the one above.

Cycles: black world, no bounces but transparent ones, denoising / adaptive
sampling / clamping off, box pixel filter 1 px, sampler seed fixed from (dataset
seed, index, camera's place in the rig).  View transform Standard, dither off: a
PNG holds the sRGB encoding of the linear image clipped at 1.0, an EXR the linear
float values.

Blender 4.2 LTS to 5.0: EEVEE is ``BLENDER_EEVEE_NEXT`` before 5.0; materials and
worlds get their node tree from ``use_nodes`` in 4.x (a no-op in 5.0); the
compositor (whose API moved in 5.0) is not used at all.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from starnav.errors import ConfigError
from starnav.config import GenConfig
from starnav.io.atomic import atomic_file
from starnav.geometry.frames import CameraModel
from starnav.probe.poses import Pose
from starnav.geometry.rigs import Rig, load_rig
from starnav.sky.stars import Sky

RENDER_RADIUS = 100.0
"""Distance (Blender units) at which star emitters are placed around the camera rig."""

PROFILE_SIGMAS = 4.0
"""Each star quad's half-width, in units of the PSF sigma (the profile is cut there)."""

PROFILE_K = PROFILE_SIGMAS ** 2 / 2.0
"""exp(-PROFILE_K |q|^2), q the quad coordinate in units of its half-width r, is a Gaussian of sigma r / PROFILE_SIGMAS."""

PIXEL_FILTER = ("BOX", 1.0)
"""Cycles pixel filter: a 1-px box, i.e. each pixel integrates its own square, as the reference does."""

EEVEE_FILTER_SIZE = 1.0
"""EEVEE's film filter radius in px (EEVEE has no box filter)."""

TRANSPARENT_BOUNCES = 16
"""Star quads a camera ray may pass through: overlapping stars add up."""

POINT_RADIUS = 0.8 * RENDER_RADIUS
"""Distance (Blender units) of unresolved bodies' quads: in front of the star shell (they add up all the same)."""

DISC_DISTANCE = 0.5 * RENDER_RADIUS
"""Distance (Blender units) of resolved bodies' emissive spheres."""

DISC_PROFILE_SAMPLES = 1024
"""Samples of a resolved body's radial profile table (starnav.render.bodies.disc_profile)."""

GLARE_DISTANCE = 0.3 * RENDER_RADIUS
"""Distance (Blender units) of the glare screen: in front of the bodies and stars, which add over it.  (Behind the
star shell, or as the world, the glare did not show through the stars' quads in Cycles 5.0: measured.)"""

EMISSION_CAP = 1.0e4
"""Largest linear level a body's peak emission, a disc's surface brightness or the glare is given (the Sun's disc
is ~1e9; EEVEE renders in half floats, which end at 65504): the images clip at 1.0, so PNGs are unchanged, and
EXRs hold at most this much there instead of the unclipped value."""

GPU_BACKENDS = ("OPTIX", "CUDA", "HIP", "ONEAPI", "METAL")
ATTRIBUTE = "star_emit"
RADIUS = "star_radius"
SHOW = "star_show"
UV = "star_uv"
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


def star_radiance_scale(sigma_px: float) -> float:
    """Peak emission per unit of flux of a star whose image is a Gaussian of ``sigma_px`` px.

    The truncated Gaussian ``exp(-b^2 / 2 s^2)``, ``b <= PROFILE_SIGMAS s``, integrates
    to ``2 pi s^2 (1 - exp(-PROFILE_K))`` px.
    """
    return 1.0 / (2.0 * math.pi * sigma_px * sigma_px * (1.0 - math.exp(-PROFILE_K)))


def sampler_seed(dataset_seed: int, index: int, camera: int) -> int:
    """Cycles' noise seed for one image: a function of (dataset seed, global index, camera's place in the rig) only.

    The seed rig's top and bottom are places 0 and 1, as in version 0.1.
    """
    h = (int(dataset_seed) * 0x9E3779B1 + int(index) * 2 + int(camera)) & 0xFFFFFFFF
    h ^= h >> 16
    h = (h * 0x85EBCA6B) & 0xFFFFFFFF
    h ^= h >> 13
    return int(h & 0x7FFFFFFF)


def camera_matrix(axes: np.ndarray) -> np.ndarray:
    """4x4 world matrix of a Blender camera at the origin from rows right, up, forward: columns right, up, -forward."""
    right, up, fwd = np.asarray(axes, dtype=np.float64)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2] = right, up, -fwd
    return m


def needs_remap(cam: CameraModel) -> bool:
    """Whether a Blender pinhole (square pixels, focal ``fx``) cannot show the camera as it is: distortion or ``fy != fx``."""
    return cam.distorted or abs(cam.fy - cam.fx) > 1e-9 * cam.fx


def boresight_key(forward: np.ndarray) -> tuple[float, ...]:
    """The camera axis up to its sign: cameras looking along opposite directions share quad sizes."""
    f = np.asarray(forward, dtype=np.float64)
    f = f if f[int(np.argmax(np.abs(f)))] > 0 else -f
    return tuple(float(v) + 0.0 for v in f)


def pinhole_directions(cam: CameraModel, axes: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each direction moved to where a square-pixel pinhole of focal ``fx`` shows the camera model's pixel, and a validity mask.

    ``(x, y)`` the undistorted normalised coordinates, ``(x_d, y_d) = cam.distort(x, y)``:
    the moved direction is ``normalise(x_d right - (fy / fx) y_d up + forward)``.  Invalid:
    behind the camera, or beyond the distortion polynomial's valid part (the rule of
    ``CameraModel.project``).
    """
    right, up, fwd = axes
    d = np.asarray(directions, dtype=np.float64)
    dr, du, df = d @ right, d @ up, d @ fwd
    front = df > 0
    safe = np.where(front, df, 1.0)
    x, y = dr / safe, -du / safe
    valid = front & (np.hypot(x, y) < 1.5 * cam.half_diagonal_tan)
    xd, yd = cam.distort(x, y)
    yb = yd * (cam.fy / cam.fx)
    v = xd[:, None] * right[None, :] - yb[:, None] * up[None, :] + fwd[None, :]
    return v / np.linalg.norm(v, axis=1, keepdims=True), valid


def transparent_emission(mat: Any, color_socket: Any) -> None:
    """Finish a node material as emission of ``color_socket`` added to a clear transparent BSDF (blended, unsampled)."""
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    emit = nodes.new("ShaderNodeEmission")
    emit.inputs["Strength"].default_value = 1.0
    links.new(color_socket, emit.inputs["Color"])
    clear = nodes.new("ShaderNodeBsdfTransparent")
    clear.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    add = nodes.new("ShaderNodeAddShader")
    links.new(clear.outputs[0], add.inputs[0])
    links.new(emit.outputs[0], add.inputs[1])
    out = nodes.new("ShaderNodeOutputMaterial")
    links.new(add.outputs[0], out.inputs["Surface"])
    if hasattr(mat, "cycles") and hasattr(mat.cycles, "emission_sampling"):
        mat.cycles.emission_sampling = "NONE"  # nothing is lit by stars or bodies: no light tree over 8,000 emitters
    if hasattr(mat, "surface_render_method"):
        mat.surface_render_method = "BLENDED"  # EEVEE: true transparency, so overlapping stars add


@contextlib.contextmanager
def _quiet_stdout():
    """Send Blender's per-render progress lines (C-level stdout) to /dev/null; stderr is kept."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):
        yield
        return
    sys.stdout.flush()
    saved = os.dup(fd)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), fd)
        yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)


class BlenderRenderer:
    """Renders every camera of a probe's rig with Cycles or EEVEE through bpy; built once per process."""

    def __init__(self, config: GenConfig, sky: Sky, rig: Rig | None = None):
        if config.engine not in ("cycles", "eevee"):
            raise ConfigError(f"--engine {config.engine}: BlenderRenderer renders cycles or eevee")
        self.config = config
        self.sky = sky
        self.rig = load_rig(config.rig, config.resolution, config.fov_deg) if rig is None else rig
        self.camera_names: tuple[str, ...] = self.rig.names
        self.bpy = _bpy()
        self.name = config.engine
        self.version = blender_version()
        self.gpu_device: str | None = None
        self._dirs_key: tuple[Any, ...] | None = None
        self._dirs: np.ndarray | None = None
        self._geometry_key: tuple[Any, ...] | None = None
        self._emit_sigma: float | None = None
        self.has_bodies = config.bodies != "none"
        self._body_key: tuple[Any, ...] | None = None
        self._body_view: Any = None
        self._discs: dict[str, dict[str, Any]] = {}
        self._pixel_dirs: dict[str, Any] = {}
        self._build()

    def sigma(self, camera: str) -> float:
        """PSF sigma in px of one camera: its own, or --psf-sigma."""
        own = self.rig.camera(camera).psf_sigma
        return self.config.psf_sigma if own is None else float(own)

    def size(self, camera: str) -> tuple[int, int]:
        """(width, height) in px of one camera's images."""
        cam = self.rig.camera(camera)
        return cam.width, cam.height

    def rho_axis(self, camera: str) -> float:
        """Angular half-width (rad, small-angle) of a star quad on the camera's axis: PROFILE_SIGMAS sigmas of its PSF."""
        return PROFILE_SIGMAS * self.sigma(camera) / self.rig.camera(camera).fx

    def cull_cos(self, camera: str) -> float:
        """Cosine to the boresight below which a star cannot reach the image: its corner plus the PSF's reach (Blender's pinhole)."""
        cam = self.rig.camera(camera)
        f = cam.fx
        if cam.width == cam.height:
            corner = math.atan(math.sqrt(2.0) * (cam.width / 2.0) / f)  # the seed's expression
        else:
            corner = math.atan(math.hypot(cam.width / 2.0, cam.height / 2.0) / f)
        return math.cos(min(corner + self.rho_axis(camera) + 2.0 / f, math.pi / 2))

    # ----------------------------------------------------------------- build
    def _build(self) -> None:
        bpy = self.bpy
        bpy.ops.wm.read_factory_settings(use_empty=True)
        scene = bpy.context.scene
        self.scene = scene
        c = self.config
        scene.render.engine = "CYCLES" if c.engine == "cycles" else eevee_engine_id(bpy)
        first = self.rig.cameras[0]
        scene.render.resolution_x, scene.render.resolution_y = first.width, first.height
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
        self.cameras = {cam.name: self._camera(cam) for cam in self.rig.cameras}
        if self.has_bodies:
            self._bodies_setup(scene)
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
        """Transparent quad emitting ``colour * exp(-PROFILE_K |q|^2)`` inside the unit disc of its coordinates q.

        On a quad of half-width ``r = PROFILE_SIGMAS * s`` that is a Gaussian of sigma
        ``s``, truncated at ``PROFILE_SIGMAS`` sigmas.  The surface is transparent, so
        overlapping stars add up instead of hiding each other.
        """
        bpy = self.bpy
        mat = bpy.data.materials.new(f"{PREFIX}_star")
        if mat.node_tree is None:
            mat.use_nodes = True  # 4.x only: 5.0 materials always have a tree
        tree = mat.node_tree
        nodes, links = tree.nodes, tree.links
        nodes.clear()

        def math_node(op: str, a: Any, b: Any = None) -> Any:
            n = nodes.new("ShaderNodeMath")
            n.operation = op
            for i, v in enumerate((a, b)):
                if v is None:
                    continue
                if isinstance(v, (int, float)):
                    n.inputs[i].default_value = float(v)
                else:
                    links.new(v, n.inputs[i])
            return n.outputs[0]

        attr = nodes.new("ShaderNodeAttribute")
        attr.attribute_type = "GEOMETRY"
        attr.attribute_name = ATTRIBUTE
        uv = nodes.new("ShaderNodeAttribute")
        uv.attribute_type = "GEOMETRY"
        uv.attribute_name = UV
        centred = nodes.new("ShaderNodeVectorMath")  # (2u - 1, 2v - 1, 0): quad coordinates in units of r
        centred.operation = "MULTIPLY_ADD"
        links.new(uv.outputs["Vector"], centred.inputs[0])
        centred.inputs[1].default_value = (2.0, 2.0, 0.0)
        centred.inputs[2].default_value = (-1.0, -1.0, 0.0)
        q = nodes.new("ShaderNodeVectorMath")
        q.operation = "DOT_PRODUCT"
        links.new(centred.outputs["Vector"], q.inputs[0])
        links.new(centred.outputs["Vector"], q.inputs[1])
        profile = math_node("EXPONENT", math_node("MULTIPLY", q.outputs["Value"], -PROFILE_K))
        weight = math_node("MULTIPLY", profile, math_node("LESS_THAN", q.outputs["Value"], 1.0))
        tint = nodes.new("ShaderNodeVectorMath")
        tint.operation = "SCALE"
        links.new(attr.outputs["Color"], tint.inputs[0])
        links.new(weight, tint.inputs["Scale"])
        transparent_emission(mat, tint.outputs["Vector"])
        return mat

    def _points_node_group(self, material: Any) -> Any:
        """Geometry nodes: each shown star vertex -> a 2r x 2r quad facing the origin, realised into one mesh."""
        bpy = self.bpy
        ng = bpy.data.node_groups.new(f"{PREFIX}_stars", "GeometryNodeTree")
        ng.interface.new_socket(name="Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
        ng.interface.new_socket(name="Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
        if hasattr(ng, "is_modifier"):
            ng.is_modifier = True
        nodes, links = ng.nodes, ng.links

        def named(name: str, data_type: str) -> Any:
            n = nodes.new("GeometryNodeInputNamedAttribute")
            n.data_type = data_type
            n.inputs["Name"].default_value = name
            return n.outputs["Attribute"]

        gin = nodes.new("NodeGroupInput")
        gout = nodes.new("NodeGroupOutput")
        grid = nodes.new("GeometryNodeMeshGrid")
        grid.inputs["Size X"].default_value = grid.inputs["Size Y"].default_value = 2.0
        grid.inputs["Vertices X"].default_value = grid.inputs["Vertices Y"].default_value = 2
        store_uv = nodes.new("GeometryNodeStoreNamedAttribute")
        store_uv.data_type = "FLOAT2"
        store_uv.domain = "CORNER"
        store_uv.inputs["Name"].default_value = UV
        links.new(grid.outputs["Mesh"], store_uv.inputs["Geometry"])
        links.new(grid.outputs["UV Map"], store_uv.inputs["Value"])
        align = nodes.new("FunctionNodeAlignRotationToVector")
        align.axis = "Z"
        links.new(nodes.new("GeometryNodeInputPosition").outputs["Position"], align.inputs["Vector"])
        inst = nodes.new("GeometryNodeInstanceOnPoints")
        links.new(gin.outputs["Geometry"], inst.inputs["Points"])
        links.new(named(SHOW, "BOOLEAN"), inst.inputs["Selection"])
        links.new(store_uv.outputs["Geometry"], inst.inputs["Instance"])
        links.new(align.outputs["Rotation"], inst.inputs["Rotation"])
        links.new(named(RADIUS, "FLOAT"), inst.inputs["Scale"])
        realize = nodes.new("GeometryNodeRealizeInstances")
        links.new(inst.outputs["Instances"], realize.inputs["Geometry"])
        set_mat = nodes.new("GeometryNodeSetMaterial")
        set_mat.inputs["Material"].default_value = material
        links.new(realize.outputs["Geometry"], set_mat.inputs["Geometry"])
        links.new(set_mat.outputs["Geometry"], gout.inputs["Geometry"])
        return ng

    def _star_object(self, material: Any) -> Any:
        bpy = self.bpy
        n = len(self.sky)
        mesh = bpy.data.meshes.new(f"{PREFIX}_stars")
        mesh.vertices.add(n)
        mesh.attributes.new(ATTRIBUTE, "FLOAT_COLOR", "POINT")
        mesh.attributes.new(RADIUS, "FLOAT", "POINT")
        mesh.attributes.new(SHOW, "BOOLEAN", "POINT")
        self.mesh = mesh
        self._set_emission(self.sigma(self.camera_names[0]))
        obj = bpy.data.objects.new(f"{PREFIX}_stars", mesh)
        self.scene.collection.objects.link(obj)
        mod = obj.modifiers.new("points", "NODES")
        mod.node_group = self._points_node_group(material)
        return obj

    def _set_emission(self, sigma: float) -> None:
        """Peak emission of every star for a PSF of ``sigma`` px: total signal = sky.flux (no-op when already set)."""
        if sigma == self._emit_sigma:
            return
        n = len(self.sky)
        radiance = star_radiance_scale(sigma)
        emit = np.concatenate([self.sky.rgb * (self.sky.flux * radiance)[:, None], np.ones((n, 1))], axis=1)
        self.mesh.attributes[ATTRIBUTE].data.foreach_set("color", emit.astype(np.float32).ravel())
        self._emit_sigma = sigma

    def _camera(self, model: CameraModel) -> Any:
        """A Blender pinhole for one rig camera: horizontal sensor fit at its hfov, so its focal length is ``fx`` px."""
        bpy = self.bpy
        cam = bpy.data.cameras.new(f"{PREFIX}_{model.name}")
        cam.type = "PERSP"
        cam.sensor_fit = "HORIZONTAL"
        cam.lens_unit = "FOV"
        cam.angle = math.radians(model.hfov_deg)
        # The sensor height a square-pixel image of this aspect uses (angle_y); only the width fits.
        cam.sensor_height = cam.sensor_width * model.height / model.width
        cam.shift_x = cam.shift_y = 0.0
        cam.clip_start = RENDER_RADIUS * 0.01
        cam.clip_end = RENDER_RADIUS * 10.0
        obj = bpy.data.objects.new(f"{PREFIX}_{model.name}", cam)
        self.scene.collection.objects.link(obj)
        return obj

    def focal_px(self, camera: str) -> tuple[float, float]:
        """(fx, fy) in px of the Blender camera as it is set up: lens / sensor width x image width, square pixels."""
        data = self.cameras[camera].data
        w, _ = self.size(camera)
        f = data.lens / data.sensor_width * w
        return f, f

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
        scene.render.filter_size = EEVEE_FILTER_SIZE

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

    # ---------------------------------------------------------------- bodies
    # The Sun, Moon and planets (--bodies): every number from starnav.sky.bodies (directions with light time and
    # aberration, magnitudes, angular radii, the disc profile, the glare); here they are only placed.

    def _bodies_setup(self, scene: Any) -> None:
        """Body point sources (a second mesh through the stars' node group and material) and the glare world."""
        from starnav.sky.bodies import body_names

        bpy = self.bpy
        n = len(body_names(self.config.bodies))
        mesh = bpy.data.meshes.new(f"{PREFIX}_body_points")
        mesh.vertices.add(n)
        mesh.attributes.new(ATTRIBUTE, "FLOAT_COLOR", "POINT")
        mesh.attributes.new(RADIUS, "FLOAT", "POINT")
        mesh.attributes.new(SHOW, "BOOLEAN", "POINT")
        self.body_mesh = mesh
        obj = bpy.data.objects.new(f"{PREFIX}_body_points", mesh)
        scene.collection.objects.link(obj)
        mod = obj.modifiers.new("points", "NODES")
        mod.node_group = self.star_object.modifiers["points"].node_group
        self.body_points = obj
        # The glare: the core's per-pixel image (starnav.render.bodies.camera_glare) on a transparent screen that fills
        # the camera's view, looked up in window coordinates, so each pixel gets exactly its own value; stars and
        # bodies add over it.  (Not the world: Cycles 5.0 showed no world through the stars' transparent quads.)
        mesh = bpy.data.meshes.new(f"{PREFIX}_glare")
        mesh.from_pydata([(-1.0, -1.0, 0.0), (1.0, -1.0, 0.0), (1.0, 1.0, 0.0), (-1.0, 1.0, 0.0)], [], [(0, 1, 2, 3)])
        mat = bpy.data.materials.new(f"{PREFIX}_glare")
        if mat.node_tree is None:
            mat.use_nodes = True
        nodes, links = mat.node_tree.nodes, mat.node_tree.links
        nodes.clear()
        coords = nodes.new("ShaderNodeTexCoord")
        tex = nodes.new("ShaderNodeTexImage")
        tex.interpolation = "Closest"
        tex.extension = "EXTEND"
        links.new(coords.outputs["Window"], tex.inputs["Vector"])
        transparent_emission(mat, tex.outputs["Color"])
        mesh.materials.append(mat)
        screen = bpy.data.objects.new(f"{PREFIX}_glare", mesh)
        scene.collection.objects.link(screen)
        screen.hide_render = True
        self._glare_tex, self._glare_screen = tex, screen

    def _replace_image(self, tex: Any, name: str, rgba: np.ndarray) -> None:
        """Give an image-texture node a new float image holding ``rgba`` (rows from the bottom), removing the old one.

        A new image, not new pixels in the old one: Cycles with persistent data keeps rendering an
        image's first pixels (measured with bpy 5.0.1), while a node's new image is always seen.
        """
        bpy = self.bpy
        height, width = (rgba.shape[0], rgba.shape[1]) if rgba.ndim == 3 else (1, rgba.shape[0])
        img = bpy.data.images.new(name, width=width, height=height, alpha=True, float_buffer=True)
        img.colorspace_settings.name = "Non-Color"
        img.pixels.foreach_set(np.ascontiguousarray(rgba, dtype=np.float32).ravel())
        img.update()
        old, tex.image = tex.image, img
        if old is not None:
            bpy.data.images.remove(old)

    def _disc(self, name: str) -> dict[str, Any]:
        """A body's emissive sphere (created once): transparent, front faces emitting the core's blurred-disc profile.

        The shader takes the ray direction ``n`` (the camera sits at the origin), the chord
        ``|n - u|`` to the body's direction ``u`` (2 sin(theta / 2), theta the angle from its
        centre), and looks the profile up in a float table over [0, chord_max]; the sphere is
        larger than the table's reach, so its tessellated outline never shows.
        """
        if name in self._discs:
            return self._discs[name]
        import bmesh

        bpy = self.bpy
        mesh = bpy.data.meshes.new(f"{PREFIX}_disc_{name}")
        bm = bmesh.new()
        bmesh.ops.create_uvsphere(bm, u_segments=32, v_segments=16, radius=1.0)
        bm.to_mesh(mesh)
        bm.free()
        mat = bpy.data.materials.new(f"{PREFIX}_disc_{name}")
        if mat.node_tree is None:
            mat.use_nodes = True
        nodes, links = mat.node_tree.nodes, mat.node_tree.links
        nodes.clear()
        geo = nodes.new("ShaderNodeNewGeometry")
        norm = nodes.new("ShaderNodeVectorMath")
        norm.operation = "NORMALIZE"
        links.new(geo.outputs["Position"], norm.inputs[0])
        chord = nodes.new("ShaderNodeVectorMath")
        chord.operation = "DISTANCE"
        links.new(norm.outputs["Vector"], chord.inputs[0])
        x = nodes.new("ShaderNodeMath")
        x.operation = "MULTIPLY"
        links.new(chord.outputs["Value"], x.inputs[0])
        uv = nodes.new("ShaderNodeCombineXYZ")
        links.new(x.outputs[0], uv.inputs["X"])
        uv.inputs["Y"].default_value = 0.5
        tex = nodes.new("ShaderNodeTexImage")
        # EEVEE samples a linearly interpolated texture through its mipmaps, which blur a table this
        # fine (many texels per pixel): it looks the nearest sample up instead (1024 over the reach).
        tex.interpolation = "Linear" if self.config.engine == "cycles" else "Closest"
        tex.extension = "EXTEND"
        links.new(uv.outputs["Vector"], tex.inputs["Vector"])
        tint = nodes.new("ShaderNodeVectorMath")
        tint.operation = "MULTIPLY"
        links.new(tex.outputs["Color"], tint.inputs[0])
        front = nodes.new("ShaderNodeMath")
        front.operation = "SUBTRACT"
        front.inputs[0].default_value = 1.0
        links.new(geo.outputs["Backfacing"], front.inputs[1])
        only_front = nodes.new("ShaderNodeVectorMath")
        only_front.operation = "SCALE"
        links.new(tint.outputs["Vector"], only_front.inputs[0])
        links.new(front.outputs[0], only_front.inputs["Scale"])
        transparent_emission(mat, only_front.outputs["Vector"])
        if hasattr(mat, "use_backface_culling"):
            mat.use_backface_culling = True
        mesh.materials.append(mat)
        obj = bpy.data.objects.new(f"{PREFIX}_disc_{name}", mesh)
        self.scene.collection.objects.link(obj)
        obj.hide_render = True
        self._discs[name] = {"object": obj, "u": chord.inputs[1], "scale": x.inputs[1], "colour": tint.inputs[1],
                             "tex": tex, "table": None}
        return self._discs[name]

    def body_view(self, pose: Pose) -> Any:
        """starnav.sky.bodies.body_view of the pose (cached per pose)."""
        from starnav.sky.bodies import body_view

        key = (pose.index, pose.epoch_tdb, pose.x, pose.z, pose.y, pose.velocity)
        if key != self._body_key:
            self._body_view = body_view(self.config, pose)
            self._body_key = key
        return self._body_view

    def _set_bodies(self, pose: Pose, camera: str, axes: np.ndarray) -> None:
        """Place the bodies one camera draws (starnav.render.bodies.camera_bodies) and its glare image."""
        from starnav.render.bodies import PixelDirections, camera_bodies, camera_glare, disc_profile

        cam = self.rig.camera(camera)
        sigma = self.sigma(camera)
        view = self.body_view(pose)
        drawn = camera_bodies(view, cam, pose.attitude, sigma)
        names = list(view.names)
        n = len(names)
        co = np.zeros((n, 3), dtype=np.float32)
        radius = np.zeros(n, dtype=np.float32)
        show = np.zeros(n, dtype=bool)
        emit = np.zeros((n, 4), dtype=np.float32)
        used: set[str] = set()
        rho, f = self.rho_axis(camera), cam.fx
        for body in drawn:
            if needs_remap(cam):
                placed, valid = pinhole_directions(cam, axes, body.unit[None, :])
                if not valid[0]:
                    continue
                u = placed[0]
            else:
                u = body.unit
            cos = float(np.clip(u @ axes[2], 0.0, 1.0))
            if not body.resolved:
                k = names.index(body.name)
                co[k] = u * POINT_RADIUS
                radius[k] = POINT_RADIUS * math.tan(rho * cos ** 1.5)
                show[k] = True
                emit[k, :3] = body.rgb * min(body.flux * star_radiance_scale(sigma), EMISSION_CAP)
                emit[k, 3] = 1.0
                continue
            disc = self._disc(body.name)
            r_max, table, integral = disc_profile(body.angular_radius * f, sigma, DISC_PROFILE_SAMPLES)
            key = (r_max, table.size, float(table[0]), float(table[table.size // 2]))
            if disc["table"] != key:
                rgba = np.repeat(table.astype(np.float32)[:, None], 4, axis=1)
                rgba[:, 3] = 1.0
                self._replace_image(disc["tex"], f"{PREFIX}_profile_{body.name}", rgba)
                disc["table"] = key
            theta_max = r_max / f
            chord_max = 2.0 * math.sin(theta_max / 2.0)
            # A pinhole shows a solid angle cos^3 times larger off axis: the surface brightness that records
            # the body's total flux is flux cos^3 / integral (px^2), capped (the image clips at 1.0 anyway).
            level = min(body.flux * cos ** 3 / integral, EMISSION_CAP)
            disc["u"].default_value = tuple(float(v) for v in u)
            disc["scale"].default_value = 1.0 / chord_max
            disc["colour"].default_value = tuple(float(v) for v in body.rgb * level)
            obj = disc["object"]
            obj.location = tuple(float(v) for v in u * DISC_DISTANCE)
            size = DISC_DISTANCE * math.sin(min(1.1 * theta_max + 1e-6, 1.2))
            obj.scale = (size, size, size)
            obj.hide_render = False
            used.add(body.name)
        for name, disc in self._discs.items():
            if name not in used and not disc["object"].hide_render:
                disc["object"].hide_render = True
        mesh = self.body_mesh
        mesh.vertices.foreach_set("co", co.ravel())
        mesh.attributes[RADIUS].data.foreach_set("value", radius)
        mesh.attributes[SHOW].data.foreach_set("value", show)
        mesh.attributes[ATTRIBUTE].data.foreach_set("color", emit.ravel())
        mesh.update()
        if camera not in self._pixel_dirs:
            self._pixel_dirs[camera] = PixelDirections(cam)
        halo = camera_glare(view, cam, pose.attitude, self.config.sun_exclusion_deg, self._pixel_dirs[camera])
        if halo is None:
            self._glare_screen.hide_render = True
            return
        rgba = np.ones((cam.height, cam.width, 4), dtype=np.float32)
        rgba[:, :, :3] = np.minimum(halo, EMISSION_CAP)[::-1]  # Blender images start at the bottom row
        self._replace_image(self._glare_tex, f"{PREFIX}_glare", rgba)
        from mathutils import Matrix

        # The screen: a square at GLARE_DISTANCE on the boresight, larger than the view (window coordinates
        # beyond [0, 1] fall outside the image).
        half = GLARE_DISTANCE * min(1.5 * cam.half_diagonal_tan, 1e3)
        m = camera_matrix(axes)
        m[:3, 3] = axes[2] * GLARE_DISTANCE
        m[:3, 0] *= half
        m[:3, 1] *= half
        self._glare_screen.matrix_world = Matrix(m.tolist())
        self._glare_screen.hide_render = False

    # ---------------------------------------------------------------- render
    def directions(self, pose: Pose) -> np.ndarray:
        """Apparent star directions from the pose: parallax, and aberration by its velocity with --aberration."""
        velocity = pose.velocity_kms if self.config.aberration else None
        key = (tuple(float(v) for v in pose.position), None if velocity is None else tuple(float(v) for v in velocity))
        if key != self._dirs_key or self._dirs is None:
            self._dirs = self.sky.directions_from(pose.position, velocity)
            self._dirs_key = key
        return self._dirs

    def set_camera(self, pose: Pose, camera: str) -> None:
        """Make the scene show one camera at the pose: star geometry, emission, resolution, world matrix, active camera."""
        from mathutils import Matrix

        cam = self.rig.camera(camera)
        axes = cam.axes(pose.attitude)
        dirs = self.directions(pose)
        sigma = self.sigma(camera)
        rho, cull = self.rho_axis(camera), self.cull_cos(camera)
        if needs_remap(cam):
            key: tuple[Any, ...] = ("moved", self._dirs_key, camera, tuple(axes.ravel()), rho, cull)
        else:
            key = ("plain", self._dirs_key, boresight_key(axes[2]), rho, cull)
        changed = key != self._geometry_key or sigma != self._emit_sigma
        if key != self._geometry_key:
            if needs_remap(cam):
                placed, valid = pinhole_directions(cam, axes, dirs)
                cos = placed @ axes[2]
                show = valid & (cos >= cull)
            else:
                placed = dirs
                cos = np.abs(dirs @ np.array(key[2]))
                show = cos >= cull
            co = (placed * RENDER_RADIUS).astype(np.float32)
            self.mesh.vertices.foreach_set("co", co.ravel())
            # A pinhole magnifies a solid angle by 1 / cos^3 off axis: shrinking the quad by
            # cos^1.5 keeps every star's image area, hence its total signal and mean sigma.
            radius = RENDER_RADIUS * np.tan(rho * np.clip(cos, 0.0, 1.0) ** 1.5)
            self.mesh.attributes[RADIUS].data.foreach_set("value", radius.astype(np.float32))
            self.mesh.attributes[SHOW].data.foreach_set("value", show)
            self._geometry_key = key
        self._set_emission(sigma)
        if changed:
            self.mesh.update()
        if self.has_bodies:
            self._set_bodies(pose, camera, axes)
        render = self.scene.render
        render.resolution_x, render.resolution_y = cam.width, cam.height
        obj = self.cameras[camera]
        obj.matrix_world = Matrix(camera_matrix(axes).tolist())
        self.scene.camera = obj

    def _render_still(self, pose: Pose, camera: str) -> None:
        self.set_camera(pose, camera)
        if self.config.engine == "cycles":
            self.scene.cycles.seed = sampler_seed(self.config.seed, pose.index, self.camera_names.index(camera))
        with _quiet_stdout():
            self.bpy.ops.render.render(write_still=False)

    def _save(self, ext: str, final: Path) -> None:
        if self._format != ext:
            self._image_settings(ext)
        result = self.bpy.data.images["Render Result"]
        with atomic_file(Path(final)) as tmp:
            result.save_render(filepath=os.fspath(tmp), scene=self.scene)

    def render_pair(self, pose: Pose, paths: dict[tuple[str, str], Path]) -> None:
        """Render every rig camera ``paths`` asks for (in rig order); write each requested (camera, ext) file atomically.

        (Named for the seed's two cameras; a rig renders all of its cameras here.)
        """
        wanted = {cam for cam, _ in paths}
        unknown = sorted(wanted - set(self.camera_names))
        if unknown:
            raise ConfigError(f"camera {unknown[0]!r} is not in rig {self.rig.name!r} ({', '.join(self.camera_names)})")
        for camera in self.camera_names:
            if camera not in wanted:
                continue
            self._render_still(pose, camera)
            for ext in ("png", "exr"):
                if (camera, ext) in paths:
                    self._save(ext, paths[(camera, ext)])
