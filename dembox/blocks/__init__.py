"""Blocks from the field: convex shapes from meshes, point clouds, Rockable shape
libraries and generators, and jointed rock masses (docs/shapes.md).

Every reader returns a Block (core vertices, sweeping radius, provenance, notes and
warnings) and raises BlockError (a ValueError with expected / found / key); turn a Block
into a dembox Shape with dembox.shapes.polyhedron_shape(name, block.vertices, block.faces,
block.radius) (a 1-vertex Block: dembox.shapes.sphere_shape(name, block.radius)).
"""
from .block import Block, BlockError
from .mesh_shape import mesh_block, points_block
from .random_rock import random_rock
from .rockable import ShpShape, read_shp, rockable_block, shp_from_shape, write_shp

__all__ = [
    "Block",
    "BlockError",
    "ShpShape",
    "mesh_block",
    "points_block",
    "random_rock",
    "read_shp",
    "rockable_block",
    "shp_from_shape",
    "write_shp",
]
