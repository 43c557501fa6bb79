"""The scene's shaders: the black world, and the transparent emission materials of stars, bodies and the glare screen.

Every material is emission added to a clear transparent BSDF (:func:`transparent_emission`), so
overlapping stars and bodies add up instead of hiding each other, and nothing is lit by them.

* Stars (and unresolved bodies): :func:`star_material` emits ``colour * exp(-PROFILE_K |q|^2)``
  inside the unit disc of the quad coordinates ``q``: on a quad of half-width ``r = PROFILE_SIGMAS s``
  a Gaussian ``exp(-b^2 / 2 s^2)`` cut at ``b = PROFILE_SIGMAS s`` and otherwise transparent.
* The Sun's glare and the resolved discs: :func:`glare_material` shows an image looked up in window coordinates, so each
  pixel gets exactly its own value.
* Unresolved bodies: :func:`body_point_material`, the stars' quads with each point's own exponent (a
  quad as wide as the core's grown stamp, the Gaussian of the PSF's sigma).
* Resolved bodies are drawn on the glare's screen: the core's per-pixel image of the discs with their phase.

Blender 4.x materials and worlds get their node tree from ``use_nodes`` (a no-op in 5.0, where the
tree always exists).  The functions take the ``bpy`` module; this module does not import it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from blender_gen.geometry import ATTRIBUTE, PREFIX, PROFILE_K, UV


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


def _node_material(bpy: Any, name: str) -> Any:
    """A new material with an empty node tree."""
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:
        mat.use_nodes = True  # 4.x only: 5.0 materials always have a tree
    mat.node_tree.nodes.clear()
    return mat


def black_world(bpy: Any, scene: Any) -> Any:
    """Give the scene a black world (background strength 0) and return it."""
    world = bpy.data.worlds.new(f"{PREFIX}_black")
    world.color = (0.0, 0.0, 0.0)
    if world.node_tree is None and hasattr(world, "use_nodes"):
        world.use_nodes = True  # 4.x; a deprecated no-op in 5.0, where the tree always exists
    if world.node_tree is not None:
        for node in world.node_tree.nodes:
            if node.type == "BACKGROUND":
                node.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
                node.inputs["Strength"].default_value = 0.0
    scene.world = world
    return world


def star_material(bpy: Any) -> Any:
    """Transparent quad emitting ``colour * exp(-PROFILE_K |q|^2)`` inside the unit disc of its coordinates q.

    ``colour`` is the point's ``ATTRIBUTE``, ``q = 2 uv - 1`` from the quad's ``UV``.  On a quad
    of half-width ``r = PROFILE_SIGMAS * s`` that is a Gaussian of sigma ``s``, truncated at
    ``PROFILE_SIGMAS`` sigmas.  The surface is transparent, so overlapping stars add up instead
    of hiding each other.
    """
    return _quad_material(bpy, f"{PREFIX}_star", per_point_k=False)


def body_point_material(bpy: Any) -> Any:
    """:func:`star_material` with each point's own exponent: ``colour * exp(-PROFILE_K a |q|^2)``, ``a`` the ``ATTRIBUTE``'s alpha.

    An unresolved body's quad is as wide as the core's grown stamp; ``a = body_quad_k / PROFILE_K``
    keeps its Gaussian at the PSF's sigma (:func:`blender_gen.geometry.body_layout`).
    """
    return _quad_material(bpy, f"{PREFIX}_body_point", per_point_k=True)


def _quad_material(bpy: Any, name: str, per_point_k: bool) -> Any:
    """The Gaussian quads' material; ``per_point_k``: the exponent scaled by the point attribute's alpha."""
    mat = _node_material(bpy, name)
    nodes, links = mat.node_tree.nodes, mat.node_tree.links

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
    exponent = math_node("MULTIPLY", q.outputs["Value"], -PROFILE_K)
    if per_point_k:
        exponent = math_node("MULTIPLY", exponent, attr.outputs["Alpha"])
    profile = math_node("EXPONENT", exponent)
    weight = math_node("MULTIPLY", profile, math_node("LESS_THAN", q.outputs["Value"], 1.0))
    tint = nodes.new("ShaderNodeVectorMath")
    tint.operation = "SCALE"
    links.new(attr.outputs["Color"], tint.inputs[0])
    links.new(weight, tint.inputs["Scale"])
    transparent_emission(mat, tint.outputs["Vector"])
    return mat


def glare_material(bpy: Any) -> tuple[Any, Any]:
    """The glare screen's material and its image-texture node: an image looked up in window coordinates, nearest texel."""
    mat = _node_material(bpy, f"{PREFIX}_glare")
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    coords = nodes.new("ShaderNodeTexCoord")
    tex = nodes.new("ShaderNodeTexImage")
    tex.interpolation = "Closest"
    tex.extension = "EXTEND"
    links.new(coords.outputs["Window"], tex.inputs["Vector"])
    transparent_emission(mat, tex.outputs["Color"])
    return mat, tex


def replace_image(bpy: Any, tex: Any, name: str, rgba: np.ndarray) -> None:
    """Give an image-texture node a new float image holding ``rgba`` (rows from the bottom), removing the old one.

    A new image, not new pixels in the old one: Cycles with persistent data keeps rendering an
    image's first pixels (measured with bpy 5.0.1), while a node's new image is always seen.
    """
    height, width = (rgba.shape[0], rgba.shape[1]) if rgba.ndim == 3 else (1, rgba.shape[0])
    img = bpy.data.images.new(name, width=width, height=height, alpha=True, float_buffer=True)
    img.colorspace_settings.name = "Non-Color"
    img.pixels.foreach_set(np.ascontiguousarray(rgba, dtype=np.float32).ravel())
    img.update()
    old, tex.image = tex.image, img
    if old is not None:
        bpy.data.images.remove(old)
