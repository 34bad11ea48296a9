"""Geometry the scenario parser derives: bevelled bricks and container walls.

Pure arithmetic (numpy), no validation messages: the parser reports problems.
"""
from __future__ import annotations

import math

import numpy as np

from ..shapes import quat_to_matrix
from .model import WALL_FACES

# box vertex k has these signs (same numbering as dembox.shapes.box_shape); faces CCW from outside
BOX_SIGNS = np.array([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
                      [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], dtype=np.float64)
BOX_FACES = ((0, 4, 7, 3), (1, 2, 6, 5), (0, 1, 5, 4), (3, 7, 6, 2), (0, 3, 2, 1), (4, 5, 6, 7))


def bevel_axes(half) -> list[tuple[int, int]]:
    """For the +x, +y, +z faces: (a, c) = the face's axis and the axis its tilt runs along.

    Each face is turned about its longer edge (the edge along the longer of its two
    other axes; on a tie, the first of them in x, y, z order), so the tilt runs along
    the other one, c."""
    out = []
    for a in range(3):
        b, c = [k for k in range(3) if k != a]
        if half[c] > half[b]:
            b, c = c, b
        out.append((a, c))
    return out


def bevel_planes(half, bevel_deg: float, bevel_faces: int):
    """The six planes (n, d), n . p <= d, of a bevelled box core with half extents `half`.

    Order: -x, +x, -y, +y, -z, +z.  The first `bevel_faces` of the +x, +y, +z faces are
    turned inwards by `bevel_deg` degrees about their longer edge lying on the -c side
    (c the axis the tilt runs along, see bevel_axes): the face through that edge becomes
    a = h_a - tan(b) (c + h_c), so the box keeps its extent along every axis.
    """
    h = [float(x) for x in half]
    beta = math.radians(bevel_deg)
    cb, sb = math.cos(beta), math.sin(beta)
    planes = []
    for a in range(3):
        n = [0.0, 0.0, 0.0]
        n[a] = -1.0
        planes.append((tuple(n), h[a]))
        n = [0.0, 0.0, 0.0]
        n[a] = 1.0
        planes.append((tuple(n), h[a]))
    for k, (a, c) in enumerate(bevel_axes(h)[:bevel_faces]):
        n = [0.0, 0.0, 0.0]
        n[a] = cb
        n[c] = sb
        planes[2 * a + 1] = (tuple(n), h[a] * cb - h[c] * sb)
    return planes


def bevelled_box_core(size, radius: float, bevel_deg: float, bevel_faces: int) -> np.ndarray:
    """The 8 core vertices (box numbering) of a box of outer `size` with bevelled faces.

    Each vertex is the intersection of its x, y and z planes (see bevel_planes).  The
    outer size (core extent + 2 radius) is exactly `size`.
    """
    half = np.asarray(size, float) / 2.0 - radius
    planes = bevel_planes(half, bevel_deg, bevel_faces)
    out = np.zeros((8, 3))
    for k, signs in enumerate(BOX_SIGNS):
        rows = [planes[2 * a + (1 if signs[a] > 0 else 0)] for a in range(3)]
        A = np.array([r[0] for r in rows])
        d = np.array([r[1] for r in rows])
        out[k] = np.linalg.solve(A, d)
    return out


def bevel_is_valid(core: np.ndarray) -> bool:
    """Every vertex on the + side of an axis lies beyond its partner on the - side."""
    for k, signs in enumerate(BOX_SIGNS):
        for a in range(3):
            if signs[a] > 0:
                partner = [j for j, s2 in enumerate(BOX_SIGNS)
                           if s2[a] < 0 and all(s2[o] == signs[o] for o in range(3) if o != a)][0]
                if not core[k, a] > core[partner, a]:
                    return False
    return True


def wall_box(size, thickness: float, wall: str):
    """Local centre and outer size of one wall in the box frame (inner volume centred at 0).

    The wall's inner face lies on the face of the inner volume it closes; every wall
    spans the whole outer extent of the box (inner size + 2 thicknesses) along its two
    other axes, so that the walls close the edges and corners."""
    axis, sign = WALL_FACES[wall]
    L = [float(x) for x in size]
    t = float(thickness)
    centre = [0.0, 0.0, 0.0]
    centre[axis] = sign * (L[axis] / 2.0 + t / 2.0)
    dims = [L[k] + 2.0 * t for k in range(3)]
    dims[axis] = t
    return tuple(centre), tuple(dims)


def container_wall(position, orientation, size, thickness: float, wall: str):
    """World centre and outer size of a wall (orientation = box frame -> world)."""
    c, dims = wall_box(size, thickness, wall)
    R = quat_to_matrix(orientation)
    world = np.asarray(position, float) + R @ np.asarray(c, float)
    return tuple(float(x) for x in world), dims
