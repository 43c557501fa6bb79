"""The Sun, Moon and planets (``--bodies``) as Blender objects, placed per camera.

Every number comes from :mod:`starnav.sky.bodies` and :mod:`starnav.render.bodies` (``body_view``:
directions with light time and aberration, magnitudes, angular radii; ``camera_bodies``: which
bodies a camera draws, resolved or not, by the reference renderer's rule; ``disc_profile``;
``camera_glare``), turned into positions and levels by :func:`blender_gen.geometry.body_layout`;
here they are only put into the scene (docs/guides/blender.md).

* Unresolved bodies are vertices of a second point mesh through the stars' node group and
  material: Gaussian quads like the stars.
* A resolved body is an emissive, transparent UV sphere (front faces only) whose shader looks the
  core's PSF-blurred uniform-disc profile up by the chord from the body's direction
  (:func:`blender_gen.materials.disc_material`); the sphere is larger than the table's reach, so
  its tessellated outline never shows.
* The Sun's glare is the core's per-pixel image on a transparent screen that fills the camera's
  view, looked up in window coordinates, so each pixel gets exactly its own value; stars and
  bodies add over it.  (Not the world: Cycles 5.0 shows no world through the stars' transparent quads.)

Without bodies none of these objects exist.  ``bmesh`` and ``mathutils`` (Blender's modules) are
imported when first needed; the ``bpy`` module is passed in.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from blender_gen.geometry import PREFIX, body_layout, glare_matrix, glare_rgba, profile_rgba
from blender_gen.materials import disc_material, glare_material, replace_image
from blender_gen.points import point_mesh, point_object, set_emission, set_points
from starnav.config import GenConfig
from starnav.geometry.frames import CameraModel


class BodyObjects:
    """The bodies' objects in one scene: the point mesh, the glare screen and a sphere per resolved body."""

    def __init__(self, bpy: Any, scene: Any, config: GenConfig, node_group: Any):
        """Body point sources (a second mesh through the stars' ``node_group``) and the glare screen, hidden."""
        from starnav.sky.bodies import body_names

        self.bpy = bpy
        self.scene = scene
        self.config = config
        self.discs: dict[str, dict[str, Any]] = {}
        self._pixel_dirs: dict[str, Any] = {}
        n = len(body_names(config.bodies))
        self.mesh = point_mesh(bpy, f"{PREFIX}_body_points", n)
        self.points, mod = point_object(bpy, scene, f"{PREFIX}_body_points", self.mesh)
        mod.node_group = node_group
        mesh = bpy.data.meshes.new(f"{PREFIX}_glare")
        mesh.from_pydata([(-1.0, -1.0, 0.0), (1.0, -1.0, 0.0), (1.0, 1.0, 0.0), (-1.0, 1.0, 0.0)], [], [(0, 1, 2, 3)])
        mat, self.glare_tex = glare_material(bpy)
        mesh.materials.append(mat)
        screen = bpy.data.objects.new(f"{PREFIX}_glare", mesh)
        scene.collection.objects.link(screen)
        screen.hide_render = True
        self.glare_screen = screen

    def disc(self, name: str) -> dict[str, Any]:
        """A body's emissive sphere (created once, hidden): its object, shader inputs and current table key."""
        if name in self.discs:
            return self.discs[name]
        import bmesh

        bpy = self.bpy
        mesh = bpy.data.meshes.new(f"{PREFIX}_disc_{name}")
        bm = bmesh.new()
        bmesh.ops.create_uvsphere(bm, u_segments=32, v_segments=16, radius=1.0)
        bm.to_mesh(mesh)
        bm.free()
        mat, inputs = disc_material(bpy, name, self.config.engine)
        mesh.materials.append(mat)
        obj = bpy.data.objects.new(f"{PREFIX}_disc_{name}", mesh)
        self.scene.collection.objects.link(obj)
        obj.hide_render = True
        self.discs[name] = {"object": obj, **inputs, "table": None}
        return self.discs[name]

    def place(self, view: Any, attitude: np.ndarray, cam: CameraModel, camera: str, axes: np.ndarray,
              sigma: float) -> None:
        """Show the bodies of ``view`` that one camera draws (starnav.render.bodies.camera_bodies) and its glare image."""
        from starnav.render.bodies import PixelDirections, camera_bodies, camera_glare

        drawn = camera_bodies(view, cam, attitude, sigma)
        co, radius, show, emit, placements = body_layout(drawn, list(view.names), cam, axes, sigma)
        used: set[str] = set()
        for p in placements:
            disc = self.disc(p.name)
            if disc["table"] != p.table_key:
                replace_image(self.bpy, disc["tex"], f"{PREFIX}_profile_{p.name}", profile_rgba(p.table))
                disc["table"] = p.table_key
            disc["u"].default_value = p.u
            disc["scale"].default_value = p.scale
            disc["colour"].default_value = p.colour
            obj = disc["object"]
            obj.location = p.location
            obj.scale = (p.size, p.size, p.size)
            obj.hide_render = False
            used.add(p.name)
        for name, disc in self.discs.items():
            if name not in used and not disc["object"].hide_render:
                disc["object"].hide_render = True
        set_points(self.mesh, co, radius, show)
        set_emission(self.mesh, emit)
        self.mesh.update()
        if camera not in self._pixel_dirs:
            self._pixel_dirs[camera] = PixelDirections(cam)
        halo = camera_glare(view, cam, attitude, self.config.sun_exclusion_deg, self._pixel_dirs[camera])
        if halo is None:
            self.glare_screen.hide_render = True
            return
        replace_image(self.bpy, self.glare_tex, f"{PREFIX}_glare", glare_rgba(halo, cam))
        from mathutils import Matrix

        self.glare_screen.matrix_world = Matrix(glare_matrix(cam, axes).tolist())
        self.glare_screen.hide_render = False
