"""Point meshes: one vertex per star (or unresolved body), drawn as Gaussian quads by a geometry-nodes group.

A point mesh carries per-vertex attributes ``ATTRIBUTE`` (linear RGB x peak emission),
``RADIUS`` and ``SHOW`` (:mod:`blender_gen.geometry`).  A geometry-nodes modifier
(:func:`points_node_group`) instances a quad facing the origin on every shown vertex and
realises them into one mesh with the star material (:func:`blender_gen.materials.star_material`).
The functions take the ``bpy`` module; this module does not import it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from blender_gen.geometry import ATTRIBUTE, RADIUS, SHOW, UV


def points_node_group(bpy: Any, name: str, material: Any) -> Any:
    """Geometry nodes: each shown vertex -> a 2r x 2r quad facing the origin (r its RADIUS), realised into one mesh."""
    ng = bpy.data.node_groups.new(name, "GeometryNodeTree")
    ng.interface.new_socket(name="Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    ng.interface.new_socket(name="Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    if hasattr(ng, "is_modifier"):
        ng.is_modifier = True
    nodes, links = ng.nodes, ng.links

    def named(attribute: str, data_type: str) -> Any:
        n = nodes.new("GeometryNodeInputNamedAttribute")
        n.data_type = data_type
        n.inputs["Name"].default_value = attribute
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


def point_mesh(bpy: Any, name: str, n: int) -> Any:
    """A mesh of ``n`` vertices with the point attributes (emission, radius, shown), all zero."""
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(n)
    mesh.attributes.new(ATTRIBUTE, "FLOAT_COLOR", "POINT")
    mesh.attributes.new(RADIUS, "FLOAT", "POINT")
    mesh.attributes.new(SHOW, "BOOLEAN", "POINT")
    return mesh


def point_object(bpy: Any, scene: Any, name: str, mesh: Any) -> tuple[Any, Any]:
    """An object of a point mesh, linked to the scene, and its (empty) geometry-nodes modifier ``points``."""
    obj = bpy.data.objects.new(name, mesh)
    scene.collection.objects.link(obj)
    return obj, obj.modifiers.new("points", "NODES")


def set_points(mesh: Any, co: np.ndarray, radius: np.ndarray, show: np.ndarray) -> None:
    """Write the vertices' positions (flat float32), quad half-widths (float32) and shown flags."""
    mesh.vertices.foreach_set("co", co)
    mesh.attributes[RADIUS].data.foreach_set("value", radius)
    mesh.attributes[SHOW].data.foreach_set("value", show)


def set_emission(mesh: Any, emit: np.ndarray) -> None:
    """Write the vertices' RGBA emission (flat float32)."""
    mesh.attributes[ATTRIBUTE].data.foreach_set("color", emit)
