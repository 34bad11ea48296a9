"""A terrain surface as one fixed body of the engine (docs/terrain.md, "Contact with triangles").

A terrain support (dembox.terrain.TerrainSurface) becomes a single open spheropolyhedron
whose faces are its triangles: a block's vertex meets the *closest* feature of the whole
surface (a face, an edge, a vertex), so that where two triangles meet it sees one surface,
not two (no doubled force at a shared edge, no bump; an edge is the closest feature only
where it is a real crest).  Two kinds of feature of the surface are kept out because they
would count a contact twice on a flat surface:

* **flat edges**: interior edges whose two triangles are coplanar within FLAT_ANGLE make
  no edge-edge contact (a block's edge lying on a plane of many triangles crosses them
  without a contact: its vertices carry it, as on one rectangle);
* **non-corner vertices**: a vertex of the surface meets a block's face only where the
  surface has a true corner there (a peak, the corner of the sheet's boundary): its
  normal cone, {n : (u - w) . n <= 0 for its neighbours u}, has an interior (by at least
  FLAT_ANGLE).  A vertex inside a flat region, on a straight crest or a straight
  boundary, or at a saddle, has none.

At run time two cone tests keep the contacts of the remaining crests and corners to where
they are the surface's extreme points (detection.vertex_group_contact,
detection.edge_group_contact): a surface vertex w touches a block's face with normal n
(from the surface to the block) only when (u - w) . n <= 0 for all its neighbours u, a
crest edge touches a block's edge only when n leans away from both its triangles.

The body's features are listed per contact group through a static grid of its triangles
(mesh_grid): a block tests only the triangles near it.  All of this is numpy: nothing is
compiled here.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import shapes as shp

#: interior edges whose triangles deviate from coplanar by less than this (rad) are flat; a
#: vertex is a corner when its normal cone holds a cone of this half-angle (1 mrad: a 2 m
#: block lying across such a fold would press into it by at most 1 mm, against sweeping
#: radii of about 1 cm; the rounding of coplanar triangles is ~1e-15)
FLAT_ANGLE = 1.0e-3
#: cone tests at run time accept a normal up to this sine outside the cone (rounding)
CONE_TOLERANCE = 1.0e-9

EDGE_FLAT = 1          # shape_edge_flags bit: no edge-edge contact (the others pass the crest cone test)
VERTEX_CORNER = 1      # shape_vertex_flags bit: may meet a block's face (cone test at run time)


@dataclass(frozen=True)
class MeshTopology:
    """Edges and adjacency of a triangle surface, and the classification above.

    edges (ne, 2) vertex pairs (sorted, unique, in lexicographic order); edge_faces (ne, 2)
    the triangles on either side (-1: boundary); tri_edges (nt, 3) the edge of each
    triangle side (side k: vertices k, k + 1); edge_opposite (ne, 2) the vertex of each
    adjacent triangle not on the edge (-1: none); edge_flags (ne,) EDGE_*; vertex_face
    (nv,) the lowest triangle using the vertex; vertex_flags (nv,) VERTEX_*."""
    edges: np.ndarray
    edge_faces: np.ndarray
    tri_edges: np.ndarray
    edge_opposite: np.ndarray
    edge_flags: np.ndarray
    vertex_face: np.ndarray
    vertex_flags: np.ndarray


def mesh_topology(vertices: np.ndarray, triangles: np.ndarray) -> MeshTopology:
    """The topology and classification of a triangle surface (vectorized; raises
    ValueError for an edge shared by more than two triangles)."""
    v = np.asarray(vertices, float)
    t = np.asarray(triangles, np.int64)
    nt = t.shape[0]
    nv = v.shape[0]
    a = t.reshape(-1)
    b = np.roll(t, -1, axis=1).reshape(-1)
    lo = np.minimum(a, b)
    hi = np.maximum(a, b)
    key = lo * nv + hi
    edge_key, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    if np.any(counts > 2):
        bad = int(edge_key[np.argmax(counts > 2)])
        raise ValueError(f"edge ({bad // nv}, {bad % nv}) is shared by {int(counts.max())} triangles")
    ne = edge_key.shape[0]
    edges = np.stack([edge_key // nv, edge_key % nv], axis=1).astype(np.int64)
    tri_edges = inverse.reshape(nt, 3).astype(np.int64)
    side_face = np.repeat(np.arange(nt, dtype=np.int64), 3)
    side_opp = np.roll(t, -2, axis=1).reshape(-1)         # side k (k, k+1): opposite vertex k+2
    order = np.argsort(inverse, kind="stable")             # sides grouped by edge, lower face first
    first = np.zeros(ne, np.int64)
    first[1:] = np.cumsum(counts)[:-1]
    edge_faces = np.full((ne, 2), -1, np.int64)
    edge_opp = np.full((ne, 2), -1, np.int64)
    edge_faces[:, 0] = side_face[order[first]]
    edge_opp[:, 0] = side_opp[order[first]]
    two = counts == 2
    edge_faces[two, 1] = side_face[order[first[two] + 1]]
    edge_opp[two, 1] = side_opp[order[first[two] + 1]]
    # flat interior edges: the in-plane inward directions of the two triangles, m0 and m1
    # (unit, perpendicular to the edge), are opposite within FLAT_ANGLE: |m0 + m1| = 2 sin(d/2)
    flags = np.zeros(ne, np.int64)
    if np.any(two):
        e = edges[two]
        p = v[e[:, 0]]
        d = v[e[:, 1]] - p
        d /= np.linalg.norm(d, axis=1)[:, None]

        def inward(o):
            w = v[o] - p
            w -= np.sum(w * d, axis=1)[:, None] * d
            return w / np.linalg.norm(w, axis=1)[:, None]
        m0 = inward(edge_opp[two, 0])
        m1 = inward(edge_opp[two, 1])
        flat = np.linalg.norm(m0 + m1, axis=1) < 2.0 * math.sin(0.5 * FLAT_ANGLE)
        flags[two] = np.where(flat, EDGE_FLAT, 0)
    vf = np.full(nv, nt, np.int64)
    np.minimum.at(vf, t.reshape(-1), np.repeat(np.arange(nt, dtype=np.int64), 3))
    vertex_face = np.where(vf < nt, vf, -1)
    vertex_flags = np.where(_corner_vertices(v, edges, flags), VERTEX_CORNER, 0).astype(np.int64)
    return MeshTopology(edges=edges, edge_faces=edge_faces, tri_edges=tri_edges, edge_opposite=edge_opp,
                        edge_flags=flags, vertex_face=vertex_face, vertex_flags=vertex_flags)


def _corner_vertices(v: np.ndarray, edges: np.ndarray, edge_flags: np.ndarray) -> np.ndarray:
    """(nv,) bool: the vertices whose normal cone has an interior of half-angle FLAT_ANGLE.

    With D the unit directions from w to its neighbours, the cone {n : d . n <= 0} has an
    interior iff the origin is outside conv(D); its widest inscribed cone has half-angle
    asin |p|, p the point of conv(D) nearest the origin.  A vertex whose edges are all flat
    (inside a plane) has none.  For the others Gilbert's algorithm approaches p from inside
    conv(D), vectorized over the vertices of each degree: |x| bounds |p| from above, x . s / |x|
    (s the support point of conv(D) along -x) from below; a vertex is decided as soon as
    one bound passes sin(FLAT_ANGLE), and one still undecided after the last iteration
    (|p| within rounding of the threshold) is taken as no corner."""
    nv = v.shape[0]
    nbr = np.concatenate([edges, edges[:, ::-1]])
    flags = np.concatenate([edge_flags, edge_flags])
    order = np.lexsort((nbr[:, 1], nbr[:, 0]))
    nbr = nbr[order]
    flags = flags[order]
    deg = np.bincount(nbr[:, 0], minlength=nv)
    start = np.zeros(nv + 1, np.int64)
    np.cumsum(deg, out=start[1:])
    not_flat = np.bincount(nbr[:, 0], weights=((flags & EDGE_FLAT) == 0).astype(float), minlength=nv) > 0
    corner = np.zeros(nv, bool)
    s_min = math.sin(FLAT_ANGLE)
    for k in np.unique(deg[not_flat]):
        w = np.flatnonzero(not_flat & (deg == k))
        idx = start[w][:, None] + np.arange(k)[None, :]
        d = v[nbr[idx, 1]] - v[w][:, None, :]                 # (n, k, 3)
        d /= np.linalg.norm(d, axis=2)[:, :, None]
        x = d[:, 0].copy()
        todo = np.arange(w.shape[0])
        found = np.zeros(w.shape[0], bool)
        for _ in range(60):
            if todo.shape[0] == 0:
                break
            dd = d[todo]
            xt = x[todo]
            rows = np.arange(todo.shape[0])
            dots = np.einsum("nkj,nj->nk", dd, xt)
            arg = np.argmin(dots, axis=1)
            sup = dd[rows, arg]
            xs = dots[rows, arg]
            xx = np.einsum("nj,nj->n", xt, xt)
            norm = np.sqrt(xx)
            yes = xs > s_min * norm
            no = norm < s_min
            found[todo[yes]] = True
            step = xt - sup
            den = np.einsum("nj,nj->n", step, step)
            t = np.clip((xx - xs) / np.where(den > 0, den, 1.0), 0.0, 1.0)
            x[todo] = xt - t[:, None] * step
            todo = todo[~(yes | no)]
        if todo.shape[0]:
            # Gilbert's zigzag is slow where p lies inside a face of conv(D): the few left
            # are decided exactly, p being the nearest point of the simplex of up to three
            # points of D that supports conv(D) (d . p >= |p|^2 for all d)
            found[todo] = _exact_margin(d[todo]) > s_min
        corner[w] = found
    return corner


def _exact_margin(d: np.ndarray) -> np.ndarray:
    """|p| for each row of d (n, k, 3): the distance from the origin to conv(d), 0 inside."""
    n, k = d.shape[0], d.shape[1]
    best = np.zeros(n)
    cands = [(a,) for a in range(k)]
    cands += [(a, b) for a in range(k) for b in range(a + 1, k)]
    cands += [(a, b, c) for a in range(k) for b in range(a + 1, k) for c in range(b + 1, k)]
    for c in cands:
        p = _nearest_on_simplex(d[:, list(c), :])
        p2 = np.sum(p * p, axis=1)
        support = np.min(np.einsum("nkj,nj->nk", d, p), axis=1) >= p2 - 1e-12
        best = np.where(support & (p2 > best ** 2), np.sqrt(p2), best)
    return best


def _nearest_on_simplex(s: np.ndarray) -> np.ndarray:
    """The point nearest the origin of each simplex s (n, m, 3), m = 1, 2 or 3 points."""
    m = s.shape[1]
    if m == 1:
        return s[:, 0]
    if m == 2:
        a, b = s[:, 0], s[:, 1]
        ab = b - a
        den = np.sum(ab * ab, axis=1)
        t = np.clip(-np.sum(a * ab, axis=1) / np.where(den > 0, den, 1.0), 0.0, 1.0)
        return a + t[:, None] * ab
    # triangle: the origin's projection if inside, else the nearest of the three sides
    a, b, c = s[:, 0], s[:, 1], s[:, 2]
    n = np.cross(b - a, c - a)
    n2 = np.sum(n * n, axis=1)
    safe = np.where(n2 > 1e-24, n2, 1.0)
    q = (np.sum(a * n, axis=1) / safe)[:, None] * n        # projection of the origin on the plane
    inside = n2 > 1e-24
    for x, y in ((a, b), (b, c), (c, a)):
        inside &= np.sum(np.cross(y - x, q - x) * n, axis=1) >= 0.0
    best = q.copy()
    sides = [_nearest_on_simplex(np.stack([x, y], axis=1)) for x, y in ((a, b), (b, c), (c, a))]
    side = sides[0]
    for o in sides[1:]:
        side = np.where((np.sum(o * o, axis=1) < np.sum(side * side, axis=1))[:, None], o, side)
    return np.where(inside[:, None], best, side)


def surface_shape(name: str, vertices: np.ndarray, triangles: np.ndarray, radius: float,
                  topo: MeshTopology) -> "shp.Shape":
    """The surface as a Shape in the world frame (body frame = world: the body sits at the
    origin, unrotated): one face per triangle, its edges those of the topology."""
    v = np.ascontiguousarray(np.asarray(vertices, float))
    t = np.ascontiguousarray(np.asarray(triangles, np.int64))
    n = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
    n /= np.linalg.norm(n, axis=1)[:, None]
    ef = topo.edge_faces.copy()
    return shp.Shape(
        name=str(name), kind="surface", radius=float(radius),
        vertices=shp._frozen(v, np.float64), edges=shp._frozen(topo.edges, np.int64),
        face_offsets=shp._frozen(np.arange(0, 3 * t.shape[0] + 1, 3), np.int64),
        face_vertices=shp._frozen(t.reshape(-1), np.int64),
        face_normals=shp._frozen(n, np.float64), edge_faces=shp._frozen(ef, np.int64),
        volume=0.0, inertia_unit=shp._frozen(np.zeros(3), np.float64),
        frame_rotation=shp._frozen(np.array([1.0, 0.0, 0.0, 0.0]), np.float64),
        frame_offset=shp._frozen(np.zeros(3), np.float64))


# --------------------------------------------------------------------------- the grid
#: bits of a cell coordinate in a grid key (as broad_phase)
GRID_BITS = 21


@dataclass(frozen=True)
class MeshGrid:
    """Triangles by cubic cell of side `cell` (m): the occupied cells' keys (sorted), and for
    each the triangles whose bounding box meets it (CSR cell_start / cell_face, triangle
    indices local to the mesh, increasing).  Cell (a, b, c) covers
    origin + cell * [a, a+1) x [b, b+1) x [c, c+1); key (a << 2B) | (b << B) | c, B = GRID_BITS."""
    origin: np.ndarray      # (3,) m
    cell: float             # m
    keys: np.ndarray        # (ncell,) int64, sorted
    cell_start: np.ndarray  # (ncell + 1,) int64
    cell_face: np.ndarray   # (entries,) int64


def mesh_grid(vertices: np.ndarray, triangles: np.ndarray) -> MeshGrid:
    """The grid of a surface: cells of about twice the triangles' median extent, so that a
    cell holds a few triangles and a triangle lies in a few cells."""
    v = np.asarray(vertices, float)
    t = np.asarray(triangles, np.int64)
    tv = v[t]                                   # (nt, 3, 3)
    lo = tv.min(axis=1)
    hi = tv.max(axis=1)
    ext = np.max(hi - lo, axis=1)
    span = float(np.max(v.max(axis=0) - v.min(axis=0)))
    cell = max(2.0 * float(np.median(ext)), span * 2.0 ** -(GRID_BITS - 2), 1e-9)
    origin = v.min(axis=0) - 0.5 * cell
    clo = np.floor((lo - origin) / cell).astype(np.int64)
    chi = np.floor((hi - origin) / cell).astype(np.int64)
    size = chi - clo + 1
    count = np.prod(size, axis=1)
    face = np.repeat(np.arange(t.shape[0], dtype=np.int64), count)
    # the k-th cell of each triangle's block of cells
    first = np.repeat(np.cumsum(count) - count, count)
    k = np.arange(face.shape[0], dtype=np.int64) - first
    sz = size[face]
    cz = k % sz[:, 2]
    cy = (k // sz[:, 2]) % sz[:, 1]
    cx = k // (sz[:, 2] * sz[:, 1])
    c = clo[face] + np.stack([cx, cy, cz], axis=1)
    key = (c[:, 0] << (2 * GRID_BITS)) | (c[:, 1] << GRID_BITS) | c[:, 2]
    order = np.lexsort((face, key))
    key = key[order]
    face = face[order]
    keys, first_idx = np.unique(key, return_index=True)
    cell_start = np.append(first_idx, key.shape[0]).astype(np.int64)
    return MeshGrid(origin=origin, cell=cell, keys=keys.astype(np.int64), cell_start=cell_start,
                    cell_face=face.astype(np.int64))
