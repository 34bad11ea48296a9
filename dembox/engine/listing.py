"""Feature-listing primitives shared by the contact groups of convex bodies (groups.py) and
of terrain surfaces (surface.py): bounding boxes, frames, and the features of one shape
within reach of a point."""
from numba import njit

from .detection import FEATURE_EDGE, FEATURE_FACE, FEATURE_VERTEX
from .geometry import closest_on_segment


@njit(cache=True, _nrt=False, inline='always')
def core_box(b, geo):
    """Body-frame bounding box of body b's core: (lo x, y, z, hi x, y, z)."""
    bv = geo.shape_vertices
    s = geo.shape_index[b]
    v0 = geo.shape_vert_start[s]
    lx, ly, lz = bv[v0, 0], bv[v0, 1], bv[v0, 2]
    hx, hy, hz = lx, ly, lz
    for v in range(v0 + 1, geo.shape_vert_start[s + 1]):
        lx = min(lx, bv[v, 0])
        ly = min(ly, bv[v, 1])
        lz = min(lz, bv[v, 2])
        hx = max(hx, bv[v, 0])
        hy = max(hy, bv[v, 1])
        hz = max(hz, bv[v, 2])
    return lx, ly, lz, hx, hy, hz


@njit(cache=True, _nrt=False, inline='always')
def to_body(px, py, pz, b, pos, rot):
    """World point p in body b's frame: R_b^T (p - x_b)."""
    dx, dy, dz = px - pos[b, 0], py - pos[b, 1], pz - pos[b, 2]
    return (rot[b, 0, 0] * dx + rot[b, 1, 0] * dy + rot[b, 2, 0] * dz,
            rot[b, 0, 1] * dx + rot[b, 1, 1] * dy + rot[b, 2, 1] * dz,
            rot[b, 0, 2] * dx + rot[b, 1, 2] * dy + rot[b, 2, 2] * dz)


@njit(cache=True, _nrt=False, inline='always')
def to_local(src, dst, geo, pos, rot, wv, local, slot):
    """Vertices of body src in body dst's frame, into local[slot]."""
    v0 = geo.vert_start[src]
    for v in range(v0, geo.vert_start[src + 1]):
        x, y, z = to_body(wv[v, 0], wv[v, 1], wv[v, 2], dst, pos, rot)
        local[slot, v - v0, 0] = x
        local[slot, v - v0, 1] = y
        local[slot, v - v0, 2] = z


@njit(cache=True, _nrt=False, inline='always')
def box_gap2(x, y, z, lx, ly, lz, hx, hy, hz):
    """Squared distance from a point to a box (0 inside): a lower bound of the distance
    to any convex core that the box bounds."""
    gx = max(lx - x, 0.0, x - hx)
    gy = max(ly - y, 0.0, y - hy)
    gz = max(lz - z, 0.0, z - hz)
    return gx * gx + gy * gy + gz * gz


@njit(cache=True, _nrt=False, inline='always')
def boxes_apart(ax, ay, az, cx, cy, cz, lx, ly, lz, hx, hy, hz, reach):
    """True when the bounding box of segment [a, c] is more than reach from the box
    [l, h] on some axis: the segment is then farther than reach from anything in the box."""
    return (min(ax, cx) > hx + reach or max(ax, cx) < lx - reach
            or min(ay, cy) > hy + reach or max(ay, cy) < ly - reach
            or min(az, cz) > hz + reach or max(az, cz) < lz - reach)


@njit(cache=True, _nrt=False, inline='always')
def list_shape_features(px, py, pz, sd, geo, reach, write, f_cap, f, out_f):
    """The faces (plane distance and distance outside the polygon), edges and vertices of
    shape sd within reach of the point p (in sd's frame), as shape-table rows written into
    out_f (FEATURE_ROWS) from index f (below f_cap); returns the new f."""
    reach2 = reach * reach
    for face in range(geo.shape_face_start[sd], geo.shape_face_start[sd + 1]):
        margin = abs(px * geo.shape_normals[face, 0] + py * geo.shape_normals[face, 1]
                     + pz * geo.shape_normals[face, 2] - geo.shape_face_offset[face])
        if margin >= reach:
            continue
        for e in range(geo.shape_face_poly[face], geo.shape_face_poly[face + 1]):
            out = geo.shape_face_edge_offset[e] - (px * geo.shape_face_edge_normal[e, 0]
                                                   + py * geo.shape_face_edge_normal[e, 1]
                                                   + pz * geo.shape_face_edge_normal[e, 2])
            margin = max(margin, out)
        if margin < reach:
            if write and f < f_cap:
                out_f[0, f] = FEATURE_FACE
                out_f[1, f] = face
            f += 1
    for e in range(geo.shape_edge_start[sd], geo.shape_edge_start[sd + 1]):
        f = list_edge(px, py, pz, e, geo, reach2, write, f_cap, f, out_f)
    for w in range(geo.shape_vert_start[sd], geo.shape_vert_start[sd + 1]):
        f = list_vertex(px, py, pz, w, geo, reach2, write, f_cap, f, out_f)
    return f


@njit(cache=True, _nrt=False, inline='always')
def list_edge(px, py, pz, e, geo, reach2, write, f_cap, f, out_f):
    """Shape edge e into out_f at f (below f_cap) when the point p is closer to it than
    sqrt(reach2); returns the new f."""
    bv = geo.shape_vertices
    a = geo.shape_edges[e, 0]
    c = geo.shape_edges[e, 1]
    t = closest_on_segment(px, py, pz, bv[a, 0], bv[a, 1], bv[a, 2], bv[c, 0], bv[c, 1], bv[c, 2])
    qx = bv[a, 0] + t * (bv[c, 0] - bv[a, 0]) - px
    qy = bv[a, 1] + t * (bv[c, 1] - bv[a, 1]) - py
    qz = bv[a, 2] + t * (bv[c, 2] - bv[a, 2]) - pz
    if qx * qx + qy * qy + qz * qz < reach2:
        if write and f < f_cap:
            out_f[0, f] = FEATURE_EDGE
            out_f[1, f] = e
        f += 1
    return f


@njit(cache=True, _nrt=False, inline='always')
def list_vertex(px, py, pz, w, geo, reach2, write, f_cap, f, out_f):
    """Shape vertex w into out_f at f (below f_cap) when the point p is closer to it than
    sqrt(reach2); returns the new f."""
    bv = geo.shape_vertices
    qx, qy, qz = bv[w, 0] - px, bv[w, 1] - py, bv[w, 2] - pz
    if qx * qx + qy * qy + qz * qz < reach2:
        if write and f < f_cap:
            out_f[0, f] = FEATURE_VERTEX
            out_f[1, f] = w
        f += 1
    return f
