"""The Sun, Moon and planets (``--bodies``) as Blender objects, placed per camera.

Every number comes from :mod:`starnav.sky.bodies` and :mod:`starnav.render.bodies` (``body_view``:
directions with light time and aberration, magnitudes, angular radii, the Sun's direction;
``camera_bodies``: which bodies a camera draws, resolved or not, each one's centre of light and grown
stamp, by the reference renderer's rule; ``camera_screen``), turned into positions and levels by
:func:`blender_gen.geometry.body_layout`; here they are only put into the scene (docs/guides/blender.md).

* Unresolved bodies are vertices of a second point mesh through the stars' node group with
  :func:`blender_gen.materials.body_point_material`: Gaussian quads like the stars', as wide as the
  core's grown stamp, at the body's centre of light.
* The resolved discs (Lambert spheres with their phase: the terminator, the dark side black) and the
  Sun's glare are the core's per-pixel image (``camera_screen``) on a transparent screen that fills
  the camera's view, looked up in window coordinates, so each pixel gets exactly its own value; stars
  and unresolved bodies add over it.  (Not the world: Cycles 5.0 shows no world through the stars'
  transparent quads.)

Without bodies none of these objects exist.  ``mathutils`` (Blender's module) is imported when first
needed; the ``bpy`` module is passed in.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from blender_gen.geometry import PREFIX, body_layout, glare_matrix, glare_rgba
from blender_gen.materials import body_point_material, glare_material, replace_image
from blender_gen.points import point_mesh, point_object, points_node_group, set_emission, set_points
from starnav.config import GenConfig
from starnav.geometry.frames import CameraModel


class BodyObjects:
    """The bodies' objects in one scene: the point mesh of unresolved bodies and the screen of the discs and the glare."""

    def __init__(self, bpy: Any, scene: Any, config: GenConfig):
        """Body point sources (a second point mesh, with the bodies' own quad material) and the screen, hidden."""
        from starnav.sky.bodies import body_names

        self.bpy = bpy
        self.scene = scene
        self.config = config
        self._pixel_dirs: dict[str, Any] = {}
        n = len(body_names(config.bodies))
        self.mesh = point_mesh(bpy, f"{PREFIX}_body_points", n)
        self.points, mod = point_object(bpy, scene, f"{PREFIX}_body_points", self.mesh)
        mod.node_group = points_node_group(bpy, f"{PREFIX}_body_points", body_point_material(bpy))
        mesh = bpy.data.meshes.new(f"{PREFIX}_glare")
        mesh.from_pydata([(-1.0, -1.0, 0.0), (1.0, -1.0, 0.0), (1.0, 1.0, 0.0), (-1.0, 1.0, 0.0)], [], [(0, 1, 2, 3)])
        mat, self.glare_tex = glare_material(bpy)
        mesh.materials.append(mat)
        screen = bpy.data.objects.new(f"{PREFIX}_glare", mesh)
        scene.collection.objects.link(screen)
        screen.hide_render = True
        self.glare_screen = screen

    def place(self, view: Any, attitude: np.ndarray, cam: CameraModel, camera: str, axes: np.ndarray,
              sigma: float) -> None:
        """Show the bodies of ``view`` that one camera draws (starnav.render.bodies.camera_bodies) and its screen image."""
        from starnav.render.bodies import camera_bodies, camera_screen, ideal_body_floor

        floor = ideal_body_floor(self.config.png16, self.config.exr)  # the reference's floor for the same outputs
        drawn = camera_bodies(view, cam, attitude, sigma, floor)
        co, radius, show, emit = body_layout(drawn, list(view.names), cam, axes, sigma)
        set_points(self.mesh, co, radius, show)
        set_emission(self.mesh, emit)
        self.mesh.update()
        image = camera_screen(view, cam, attitude, sigma, floor, self.config.sun_exclusion_deg,
                              self._pixel_dirs.setdefault(camera, {}))
        if image is None:
            self.glare_screen.hide_render = True
            return
        replace_image(self.bpy, self.glare_tex, f"{PREFIX}_glare", glare_rgba(image, cam))
        from mathutils import Matrix

        self.glare_screen.matrix_world = Matrix(glare_matrix(cam, axes).tolist())
        self.glare_screen.hide_render = False
