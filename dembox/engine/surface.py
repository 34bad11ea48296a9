"""Contact groups with terrain surfaces (dembox.mesh_body; docs/terrain.md).

A surface is one fixed body of many triangles.  Its features are found through its
static grid of triangles (Geometry.mesh_*): a query box meets a few cells, each listing
the triangles whose bounding box meets it; a triangle met in several cells is taken in
one only (the cell holding the low corner of the intersection of its box with the query
box), so nothing is listed twice.  Each edge and vertex belongs to the lowest triangle
using it (shape_edge_face[e, 0], shape_vertex_face[v]) and is listed with it.

For a pair (free body i, surface j) the groups are those of groups.pair_groups, found
without looking at the rest of the surface:
* each vertex of i: the triangles, edges and vertices of j within reach;
* each corner of j (mesh_body.VERTEX_CORNER) within reach of i's core box: i's features
  within reach;
* each edge of i and each edge of j within reach that is not flat (mesh_body.EDGE_FLAT).
They are written, as every pair's, in increasing key order.
"""
import math

import numpy as np
from numba import njit

from ..mesh_body import EDGE_FLAT, GRID_BITS, VERTEX_CORNER

from .arrays import lower_bound, write_group
from .detection import FEATURE_FACE, SIDE_EDGE_EDGE, SIDE_VERTEX_OF_I, SIDE_VERTEX_OF_J, segment_distance2
from .listing import box_gap2, boxes_apart, core_box, list_edge, list_shape_features, list_vertex, to_body, \
    to_local

GRID_MAX = (1 << GRID_BITS) - 1


def surfaces_of(geo):
    """The `surf` argument of the listing kernels (groups, broad_phase): None in a scene
    without terrain surfaces (Numba then compiles no surface code: the branch is pruned
    on the argument's type), else geo.body_mesh."""
    return geo.body_mesh if np.any(geo.body_mesh >= 0) else None


@njit(cache=True, _nrt=False, inline='always')
def _cell_of(x, o, cell):
    c = math.floor((x - o) / cell)
    return min(max(c, 0), GRID_MAX)


@njit(cache=True, _nrt=False, inline='always')
def _cells_of_box(geo, m, lx, ly, lz, hx, hy, hz):
    """The cell ranges (ax, ay, az, bx, by, bz), inclusive, of surface m's grid met by a box."""
    o = geo.mesh_grid_origin
    cell = geo.mesh_grid_cell[m]
    return (_cell_of(lx, o[m, 0], cell), _cell_of(ly, o[m, 1], cell), _cell_of(lz, o[m, 2], cell),
            _cell_of(hx, o[m, 0], cell), _cell_of(hy, o[m, 1], cell), _cell_of(hz, o[m, 2], cell))


@njit(cache=True, _nrt=False, inline='always')
def _cell_faces(geo, m, cx, cy, cz):
    """(start, stop) into mesh_cell_face of the triangles of cell (cx, cy, cz) of surface m."""
    key = (cx << (2 * GRID_BITS)) | (cy << GRID_BITS) | cz
    lo = geo.mesh_cell_base[m]
    hi = geo.mesh_cell_base[m + 1]
    k = lower_bound(geo.mesh_cell_keys, key, lo, hi)
    if k < hi and geo.mesh_cell_keys[k] == key:
        return geo.mesh_cell_start[k], geo.mesh_cell_start[k + 1]
    return 0, 0


@njit(cache=True, _nrt=False, inline='always')
def _triangle_in_cell(geo, j, m, t, cx, cy, cz, lx, ly, lz, hx, hy, hz):
    """Whether triangle t of surface body j meets the query box [l, h] and is to be taken
    in cell (cx, cy, cz) (the cell of the low corner of its box's intersection with the
    query box)."""
    bv = geo.body_vertices
    f = geo.face_offsets[geo.face_start[j] + t]
    a = geo.face_vertex[f]
    b = geo.face_vertex[f + 1]
    c = geo.face_vertex[f + 2]
    tlx = min(bv[a, 0], bv[b, 0], bv[c, 0])
    tly = min(bv[a, 1], bv[b, 1], bv[c, 1])
    tlz = min(bv[a, 2], bv[b, 2], bv[c, 2])
    if (tlx > hx or tly > hy or tlz > hz or max(bv[a, 0], bv[b, 0], bv[c, 0]) < lx
            or max(bv[a, 1], bv[b, 1], bv[c, 1]) < ly or max(bv[a, 2], bv[b, 2], bv[c, 2]) < lz):
        return False
    o = geo.mesh_grid_origin
    cell = geo.mesh_grid_cell[m]
    return (_cell_of(max(lx, tlx), o[m, 0], cell) == cx and _cell_of(max(ly, tly), o[m, 1], cell) == cy
            and _cell_of(max(lz, tlz), o[m, 2], cell) == cz)


@njit(cache=True, _nrt=False, inline='always')
def _face_margin(px, py, pz, face, geo):
    """A lower bound on the distance from p to the shape face (its plane distance, or how
    far p's projection is outside its polygon)."""
    margin = abs(px * geo.shape_normals[face, 0] + py * geo.shape_normals[face, 1]
                 + pz * geo.shape_normals[face, 2] - geo.shape_face_offset[face])
    for e in range(geo.shape_face_poly[face], geo.shape_face_poly[face + 1]):
        out = geo.shape_face_edge_offset[e] - (px * geo.shape_face_edge_normal[e, 0]
                                               + py * geo.shape_face_edge_normal[e, 1]
                                               + pz * geo.shape_face_edge_normal[e, 2])
        margin = max(margin, out)
    return margin


@njit(cache=True, _nrt=False)
def surface_near(px, py, pz, j, geo, reach):
    """Whether the point p (in surface body j's frame) is within reach of a triangle of j
    (a lower bound of the distance below reach: a few more pairs, never fewer)."""
    m = geo.body_mesh[j]
    sf0 = geo.shape_face_start[geo.shape_index[j]]
    lx, ly, lz, hx, hy, hz = px - reach, py - reach, pz - reach, px + reach, py + reach, pz + reach
    ax, ay, az, bx, by, bz = _cells_of_box(geo, m, lx, ly, lz, hx, hy, hz)
    for cx in range(ax, bx + 1):
        for cy in range(ay, by + 1):
            for cz in range(az, bz + 1):
                s0, s1 = _cell_faces(geo, m, cx, cy, cz)
                for e in range(s0, s1):
                    if _face_margin(px, py, pz, sf0 + geo.mesh_cell_face[e], geo) < reach:
                        return True
    return False


@njit(cache=True, _nrt=False, inline='always')
def _surface_features_near(px, py, pz, j, m, geo, reach, write, f_cap, f, out_f):
    """The triangles, edges and vertices of surface body j within reach of p (j's frame),
    as shape-table rows into out_f from f; returns the new f."""
    sj = geo.shape_index[j]
    sf0 = geo.shape_face_start[sj]
    sv0 = geo.shape_vert_start[sj]
    vj0 = geo.vert_start[j]
    reach2 = reach * reach
    lx, ly, lz, hx, hy, hz = px - reach, py - reach, pz - reach, px + reach, py + reach, pz + reach
    ax, ay, az, bx, by, bz = _cells_of_box(geo, m, lx, ly, lz, hx, hy, hz)
    for cx in range(ax, bx + 1):
        for cy in range(ay, by + 1):
            for cz in range(az, bz + 1):
                s0, s1 = _cell_faces(geo, m, cx, cy, cz)
                for q in range(s0, s1):
                    t = geo.mesh_cell_face[q]
                    if not _triangle_in_cell(geo, j, m, t, cx, cy, cz, lx, ly, lz, hx, hy, hz):
                        continue
                    face = sf0 + t
                    if _face_margin(px, py, pz, face, geo) < reach:
                        if write and f < f_cap:
                            out_f[0, f] = FEATURE_FACE
                            out_f[1, f] = face
                        f += 1
                    for side in range(3):
                        e = geo.shape_face_edges[geo.shape_face_poly[face] + side]
                        if geo.shape_edge_face[e, 0] == face:
                            f = list_edge(px, py, pz, e, geo, reach2, write, f_cap, f, out_f)
                    fo = geo.face_offsets[geo.face_start[j] + t]
                    for corner in range(3):
                        w = geo.face_vertex[fo + corner] - vj0 + sv0
                        if geo.shape_vertex_face[w] == face:
                            f = list_vertex(px, py, pz, w, geo, reach2, write, f_cap, f, out_f)
    return f


@njit(cache=True, _nrt=False)
def surface_pair_groups(i, j, geo, st, skin, local, write, g_cap, f_cap, g, f, out_g, out_f):
    """groups.pair_groups for a free body i and a surface body j (see the module's text);
    local: scratch (2, max vertices per convex body, 3), its row 0 for i's vertices in j's
    frame."""
    pos, rot, wv = st.pos, st.rot, st.world_vertices
    reach = geo.radius[i] + geo.radius[j] + skin
    reach2 = reach * reach
    m = geo.body_mesh[j]
    g_first = g
    vi0 = geo.vert_start[i]
    nvi = geo.vert_start[i + 1] - vi0
    vj0 = geo.vert_start[j]
    nvj = geo.vert_start[j + 1] - vj0
    ei0 = geo.edge_start[i]
    ej0 = geo.edge_start[j]
    nej = geo.edge_start[j + 1] - ej0
    si = geo.shape_index[i]
    sj = geo.shape_index[j]
    sf0 = geo.shape_face_start[sj]
    se0 = geo.shape_edge_start[sj]
    sv0 = geo.shape_vert_start[sj]
    bv = geo.shape_vertices
    # i's vertices in j's frame, and their box
    to_local(i, j, geo, pos, rot, wv, local, 0)
    blx = bly = blz = math.inf
    bhx = bhy = bhz = -math.inf
    for k in range(nvi):
        blx, bly, blz = min(blx, local[0, k, 0]), min(bly, local[0, k, 1]), min(blz, local[0, k, 2])
        bhx, bhy, bhz = max(bhx, local[0, k, 0]), max(bhy, local[0, k, 1]), max(bhz, local[0, k, 2])
    # the vertices of i against j
    for k in range(nvi):
        f0 = f
        f = _surface_features_near(local[0, k, 0], local[0, k, 1], local[0, k, 2], j, m, geo, reach, write, f_cap,
                                   f, out_f)
        if f > f0:
            if write and g < g_cap:
                write_group(out_g, g, i, j, k, SIDE_VERTEX_OF_I, vi0 + k, -1, f0, f)
            g += 1
    # the corners of j near i's core against i
    ilx, ily, ilz, ihx, ihy, ihz = core_box(i, geo)
    lx, ly, lz, hx, hy, hz = blx - reach, bly - reach, blz - reach, bhx + reach, bhy + reach, bhz + reach
    ax, ay, az, bx, by, bz = _cells_of_box(geo, m, lx, ly, lz, hx, hy, hz)
    for cx in range(ax, bx + 1):
        for cy in range(ay, by + 1):
            for cz in range(az, bz + 1):
                s0, s1 = _cell_faces(geo, m, cx, cy, cz)
                for q in range(s0, s1):
                    t = geo.mesh_cell_face[q]
                    if not _triangle_in_cell(geo, j, m, t, cx, cy, cz, lx, ly, lz, hx, hy, hz):
                        continue
                    fo = geo.face_offsets[geo.face_start[j] + t]
                    for corner in range(3):
                        gw = geo.face_vertex[fo + corner]
                        w = gw - vj0 + sv0
                        if geo.shape_vertex_face[w] != sf0 + t or (geo.shape_vertex_flags[w] & VERTEX_CORNER) == 0:
                            continue
                        px, py, pz = to_body(wv[gw, 0], wv[gw, 1], wv[gw, 2], i, pos, rot)
                        if box_gap2(px, py, pz, ilx, ily, ilz, ihx, ihy, ihz) >= reach2:
                            continue
                        f0 = f
                        f = list_shape_features(px, py, pz, si, geo, reach, write, f_cap, f, out_f)
                        if f > f0:
                            if write and g < g_cap:
                                write_group(out_g, g, i, j, nvi + (gw - vj0), SIDE_VERTEX_OF_J, gw, -1, f0, f)
                            g += 1
    # edge-edge groups: each edge of i against the edges of j near it that are not flat
    for ea in range(ei0, geo.edge_start[i + 1]):
        u = geo.edges[ea, 0] - vi0
        w = geo.edges[ea, 1] - vi0
        pax, pay, paz = local[0, u, 0], local[0, u, 1], local[0, u, 2]
        pcx, pcy, pcz = local[0, w, 0], local[0, w, 1], local[0, w, 2]
        lx, ly, lz = min(pax, pcx) - reach, min(pay, pcy) - reach, min(paz, pcz) - reach
        hx, hy, hz = max(pax, pcx) + reach, max(pay, pcy) + reach, max(paz, pcz) + reach
        ax, ay, az, bx, by, bz = _cells_of_box(geo, m, lx, ly, lz, hx, hy, hz)
        for cx in range(ax, bx + 1):
            for cy in range(ay, by + 1):
                for cz in range(az, bz + 1):
                    s0, s1 = _cell_faces(geo, m, cx, cy, cz)
                    for q in range(s0, s1):
                        t = geo.mesh_cell_face[q]
                        if not _triangle_in_cell(geo, j, m, t, cx, cy, cz, lx, ly, lz, hx, hy, hz):
                            continue
                        face = sf0 + t
                        for side in range(3):
                            e = geo.shape_face_edges[geo.shape_face_poly[face] + side]
                            if geo.shape_edge_face[e, 0] != face or (geo.shape_edge_flags[e] & EDGE_FLAT) != 0:
                                continue
                            b0 = geo.shape_edges[e, 0]
                            b1 = geo.shape_edges[e, 1]
                            if boxes_apart(pax, pay, paz, pcx, pcy, pcz, min(bv[b0, 0], bv[b1, 0]),
                                           min(bv[b0, 1], bv[b1, 1]), min(bv[b0, 2], bv[b1, 2]),
                                           max(bv[b0, 0], bv[b1, 0]), max(bv[b0, 1], bv[b1, 1]),
                                           max(bv[b0, 2], bv[b1, 2]), reach):
                                continue
                            if segment_distance2(pax, pay, paz, pcx, pcy, pcz, bv[b0, 0], bv[b0, 1], bv[b0, 2],
                                                 bv[b1, 0], bv[b1, 1], bv[b1, 2]) < reach2:
                                if write and g < g_cap:
                                    write_group(out_g, g, i, j, nvi + nvj + (ea - ei0) * nej + (e - se0),
                                                SIDE_EDGE_EDGE, ea, ej0 + (e - se0), f, f)
                                g += 1
    if write and g <= g_cap:
        _sort_rows_by_key(out_g, g_first, g)
    return g, f


@njit(cache=True, _nrt=False, inline='always')
def _sort_rows_by_key(out_g, start, stop):
    """Insertion sort of the group rows start:stop by key (row 2); the keys are distinct."""
    for a in range(start + 1, stop):
        k = a
        while k > start and out_g[2, k - 1] > out_g[2, k]:
            for r in range(out_g.shape[0]):
                held = out_g[r, k]
                out_g[r, k] = out_g[r, k - 1]
                out_g[r, k - 1] = held
            k -= 1
