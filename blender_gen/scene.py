"""The Blender scene of a probe's rig: :class:`BlenderRenderer` builds it from the modules below and renders.

* :mod:`blender_gen.geometry` (pure numpy): camera matrices, where every star and body goes, its
  quad size and emission;
* :mod:`blender_gen.materials`: the black world and the transparent emission shaders;
* :mod:`blender_gen.points`: the star mesh (one vertex per star) and the geometry-nodes quads;
* :mod:`blender_gen.bodies`: the Sun, Moon and planets (``--bodies``; docs/guides/blender.md);
* :mod:`blender_gen.settings`: Cycles / EEVEE, samples and seeds, colour management, output formats;
* :mod:`blender_gen.exr`: linear EXRs read and written by Blender (the sensor model's input and ``--exr`` frames).

The scene: one Blender camera per rig camera (named ``starnav_<camera>``) at the world origin, its
field of view the rig camera's ``hfov`` on the horizontal sensor fit, and ``resolution_x/y`` set to
the camera's width and height before it renders: a Blender pinhole with square pixels, so its focal
length is ``fx`` on both axes.  One star mesh holds the whole sky; before each camera renders, its
vertices, quad sizes and visibility are set for that camera (rebuilt only when they differ from what
the mesh holds, so the seed's top and bottom share one), with the star emission for the camera's PSF
sigma (its own ``psf_sigma`` or ``--psf-sigma``).  With a 1-px box pixel filter each pixel then
integrates the same Gaussian over its square as the reference renderer does.  Without bodies the
scene holds only the star mesh and the cameras.

bpy is imported when a renderer is built, not when this module is.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from blender_gen import exr
from blender_gen import geometry as geo
from blender_gen.bodies import BodyObjects
from blender_gen.geometry import PREFIX, RENDER_RADIUS, camera_matrix
from blender_gen.materials import black_world, star_material
from blender_gen.points import point_mesh, point_object, points_node_group, set_emission, set_points
from blender_gen.settings import colour_management, cycles_settings, eevee_settings, film_settings, image_settings, sampler_seed
from starnav.config import GenConfig
from starnav.errors import ConfigError
from starnav.geometry.frames import CameraModel
from starnav.geometry.rigs import Rig, load_rig
from starnav.io.atomic import atomic_file
from starnav.probe.poses import Pose
from starnav.sky.stars import Sky


def _bpy():
    import bpy  # noqa: PLC0415 - imported only when a Blender engine is asked for

    return bpy


def blender_version() -> str:
    """``"blender X.Y.Z"`` of the running bpy."""
    return f"blender {_bpy().app.version_string}"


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
        self.bodies: BodyObjects | None = None
        self._body_key: tuple[Any, ...] | None = None
        self._body_view: Any = None
        self._format: str | None = None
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
        return geo.rho_axis(self.rig.camera(camera), self.sigma(camera))

    def cull_cos(self, camera: str) -> float:
        """Cosine to the boresight below which a star cannot reach the image: its corner plus the PSF's reach."""
        return geo.cull_cos(self.rig.camera(camera), self.sigma(camera))

    # ----------------------------------------------------------------- build
    def _build(self) -> None:
        bpy = self.bpy
        bpy.ops.wm.read_factory_settings(use_empty=True)
        scene = bpy.context.scene
        self.scene = scene
        first = self.rig.cameras[0]
        film_settings(bpy, scene, self.config.engine, first.width, first.height)
        colour_management(scene)
        black_world(bpy, scene)
        material = star_material(bpy)
        self.mesh = point_mesh(bpy, f"{PREFIX}_stars", len(self.sky))
        self._set_emission(self.sigma(self.camera_names[0]))
        self.star_object, mod = point_object(bpy, scene, f"{PREFIX}_stars", self.mesh)
        mod.node_group = points_node_group(bpy, f"{PREFIX}_stars", material)
        self.cameras = {cam.name: self._camera(cam) for cam in self.rig.cameras}
        if self.has_bodies:
            self.bodies = BodyObjects(bpy, scene, self.config)
        if self.config.engine == "cycles":
            self.gpu_device = cycles_settings(bpy, scene, self.config)
        else:
            eevee_settings(scene, self.config)
        self._image_settings("png")

    def _set_emission(self, sigma: float) -> None:
        """Peak emission of every star for a PSF of ``sigma`` px: total signal = sky.flux (no-op when already set)."""
        if sigma == self._emit_sigma:
            return
        set_emission(self.mesh, geo.star_emission(self.sky.rgb, self.sky.flux, sigma))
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

    def _image_settings(self, ext: str) -> None:
        image_settings(self.scene, ext, self.config.png16)
        self._format = ext

    # ---------------------------------------------------------------- render
    def body_view(self, pose: Pose) -> Any:
        """starnav.sky.bodies.body_view of the pose (cached per pose)."""
        from starnav.sky.bodies import body_view

        key = (pose.index, pose.epoch_tdb, pose.x, pose.z, pose.y, pose.velocity)
        if key != self._body_key:
            self._body_view = body_view(self.config, pose)
            self._body_key = key
        return self._body_view

    def directions(self, pose: Pose) -> np.ndarray:
        """Apparent star directions from the pose: parallax, and aberration by its velocity with --aberration."""
        velocity = pose.velocity_kms if self.config.aberration else None
        key = (tuple(float(v) for v in pose.position), None if velocity is None else tuple(float(v) for v in velocity))
        if key != self._dirs_key or self._dirs is None:
            self._dirs = self.sky.directions_from(pose.position, velocity)
            self._dirs_key = key
        return self._dirs

    def set_camera(self, pose: Pose, camera: str) -> None:
        """Make the scene show one camera at the pose: star geometry, emission, bodies, resolution, world matrix, active camera."""
        from mathutils import Matrix

        cam = self.rig.camera(camera)
        axes = cam.axes(pose.attitude)
        dirs = self.directions(pose)
        sigma = self.sigma(camera)
        rho, cull = self.rho_axis(camera), self.cull_cos(camera)
        key = geo.star_geometry_key(cam, camera, axes, self._dirs_key, rho, cull)
        changed = key != self._geometry_key or sigma != self._emit_sigma
        if key != self._geometry_key:
            set_points(self.mesh, *geo.star_instances(cam, axes, dirs, rho, cull))
            self._geometry_key = key
        self._set_emission(sigma)
        if changed:
            self.mesh.update()
        if self.bodies is not None:
            self.bodies.place(self.body_view(pose), pose.attitude, cam, camera, axes, sigma)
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

    def read_exr(self, path: str | Path) -> np.ndarray:
        """An EXR's RGB as (H, W, 3) float32, read by Blender (no OpenEXR module in Blender's Python)."""
        return exr.read_exr(self.bpy, path)

    def write_exr(self, path: str | Path, linear_rgb: np.ndarray) -> None:
        """Write (H, W, 3) linear floats as a float32 ZIP OpenEXR file, by Blender."""
        exr.write_exr(self.bpy, path, linear_rgb)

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
