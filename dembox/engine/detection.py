"""Contact detection between spheropolyhedra: feature geometry (narrow phase).

A spheropolyhedron is its core polyhedron swept by a sphere of radius r.  Two
bodies i and j touch where the distance between features of their cores is
below r_i + r_j.  Contact points come from elementary tests:

* each vertex of i against the *closest* feature of j's core: a face when the
  vertex projects inside it (vertex-face), else an edge interior
  (vertex-edge), else a vertex (vertex-vertex, kept only when the two vertices
  are each other's closest feature, and only once);
* each vertex of j against the closest feature of i's core, likewise;
* each edge of i against each edge of j whose closest points lie strictly
  inside both edges and that are not parallel (edge-edge).  A face-face
  contact is thus a set of vertex-face and edge-edge points.

A vertex makes at most one contact with a body, and moves smoothly from face
to edge to vertex of the other body: its contact *group* (the vertex and the
other body) keeps one force history.  The Verlet lists (groups.py) give
each group the few features of the other body that can come within reach
before the next rebuild; only those are tested each step.

The normal points from j to i; the contact point is the middle of the overlap
along the normal; the overlap is r_i + r_j - distance.
"""
import math

from numba import njit

from ..mesh_body import CONE_TOLERANCE
from .geometry import closest_on_segment

KIND_NONE = 0
KIND_VERTEX_VERTEX = 1
KIND_VERTEX_EDGE = 2
KIND_EDGE_EDGE = 3
KIND_VERTEX_FACE = 4
KIND_NAMES = {1: "vertex-vertex", 2: "vertex-edge", 3: "edge-edge", 4: "vertex-face"}

FEATURE_NONE = 0
FEATURE_VERTEX = 1
FEATURE_EDGE = 2
FEATURE_FACE = 3

# group sides
SIDE_VERTEX_OF_I = 0
SIDE_VERTEX_OF_J = 1
SIDE_EDGE_EDGE = 2

PARALLEL_TOL = 1.0e-10  # sin^2 of the angle below which two edges count as parallel


@njit(cache=True, inline="always", _nrt=False)
def point_face(px, py, pz, f, geo, wv, wn):
    """Signed distance of p above face f's plane, and whether p projects inside the face."""
    fnx, fny, fnz = wn[f, 0], wn[f, 1], wn[f, 2]
    start = geo.face_offsets[f]
    stop = geo.face_offsets[f + 1]
    v0 = geo.face_vertex[start]
    d = (px - wv[v0, 0]) * fnx + (py - wv[v0, 1]) * fny + (pz - wv[v0, 2]) * fnz
    m = stop - start
    for k in range(start, stop):
        a = geo.face_vertex[k]
        c = geo.face_vertex[start + (k - start + 1) % m]
        ex = wv[c, 0] - wv[a, 0]
        ey = wv[c, 1] - wv[a, 1]
        ez = wv[c, 2] - wv[a, 2]
        # inward in-plane normal of this polygon edge: n x e
        mx = fny * ez - fnz * ey
        my = fnz * ex - fnx * ez
        mz = fnx * ey - fny * ex
        if (px - wv[a, 0]) * mx + (py - wv[a, 1]) * my + (pz - wv[a, 2]) * mz < 0.0:
            return d, False
    return d, True


@njit(cache=True, _nrt=False, inline='always')
def segment_distance2(p1x, p1y, p1z, q1x, q1y, q1z, p2x, p2y, p2z, q2x, q2y, q2z):
    """Squared distance between the segments [p1, q1] and [p2, q2]: the clamped closest
    points (Ericson, Real-Time Collision Detection, 5.1.9), near-parallel segments
    (sin^2 of their angle below 1e-12) and degenerate ones (a point) included."""
    d1x, d1y, d1z = q1x - p1x, q1y - p1y, q1z - p1z
    d2x, d2y, d2z = q2x - p2x, q2y - p2y, q2z - p2z
    rx, ry, rz = p1x - p2x, p1y - p2y, p1z - p2z
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    b = d1x * d2x + d1y * d2y + d1z * d2z
    c = d1x * rx + d1y * ry + d1z * rz
    f = d2x * rx + d2y * ry + d2z * rz
    denom = a * e - b * b
    s = 0.0
    if denom > 1.0e-12 * a * e:
        s = min(1.0, max(0.0, (b * f - c * e) / denom))
    t = (b * s + f) / e if e > 0.0 else 0.0
    if t < 0.0:
        t = 0.0
        s = min(1.0, max(0.0, -c / a)) if a > 0.0 else 0.0
    elif t > 1.0:
        t = 1.0
        s = min(1.0, max(0.0, (b - c) / a)) if a > 0.0 else 0.0
    dx = p1x + s * d1x - (p2x + t * d2x)
    dy = p1y + s * d1y - (p2y + t * d2y)
    dz = p1z + s * d1z - (p2z + t * d2z)
    return dx * dx + dy * dy + dz * dz


@njit(cache=True, _nrt=False)
def closest_feature(px, py, pz, b, geo, wv, wn):
    """Closest feature of body b's whole core to the point p (all features tested).

    Returns (feature_type, feature_index, distance, cx, cy, cz, nx, ny, nz):
    c is the closest point on the core, n the unit direction from c to p.
    """
    best = math.inf
    ftype = FEATURE_NONE
    feat = -1
    cx = cy = cz = nx = ny = nz = 0.0
    for f in range(geo.face_start[b], geo.face_start[b + 1]):
        d, inside = point_face(px, py, pz, f, geo, wv, wn)
        if d >= 0.0 and inside and d < best:
            best = d
            ftype = FEATURE_FACE
            feat = f
            cx, cy, cz = px - d * wn[f, 0], py - d * wn[f, 1], pz - d * wn[f, 2]
            nx, ny, nz = wn[f, 0], wn[f, 1], wn[f, 2]
    tie = 1.0e-12 * geo.core_radius[b]
    for e in range(geo.edge_start[b], geo.edge_start[b + 1]):
        res = _edge_distance(px, py, pz, e, geo, wv)
        if res[0] and res[1] < best - tie:
            best = res[1]
            ftype = FEATURE_EDGE
            feat = e
            cx, cy, cz, nx, ny, nz = res[2], res[3], res[4], res[5], res[6], res[7]
    for v in range(geo.vert_start[b], geo.vert_start[b + 1]):
        res = _vertex_distance(px, py, pz, v, wv)
        if res[0] and res[1] < best - tie:
            best = res[1]
            ftype = FEATURE_VERTEX
            feat = v
            cx, cy, cz, nx, ny, nz = res[2], res[3], res[4], res[5], res[6], res[7]
    return ftype, feat, best, cx, cy, cz, nx, ny, nz


@njit(cache=True, inline="always", _nrt=False)
def _edge_distance(px, py, pz, e, geo, wv):
    a = geo.edges[e, 0]
    c = geo.edges[e, 1]
    ax, ay, az = wv[a, 0], wv[a, 1], wv[a, 2]
    bx, by, bz = wv[c, 0], wv[c, 1], wv[c, 2]
    t = closest_on_segment(px, py, pz, ax, ay, az, bx, by, bz)
    if t <= 0.0 or t >= 1.0:
        return False, math.inf, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    qx = ax + t * (bx - ax)
    qy = ay + t * (by - ay)
    qz = az + t * (bz - az)
    dist = math.sqrt((px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2)
    if dist <= 0.0:
        return False, math.inf, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    return True, dist, qx, qy, qz, (px - qx) / dist, (py - qy) / dist, (pz - qz) / dist


@njit(cache=True, inline="always", _nrt=False)
def _vertex_distance(px, py, pz, v, wv):
    qx, qy, qz = wv[v, 0], wv[v, 1], wv[v, 2]
    dist = math.sqrt((px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2)
    if dist <= 0.0:
        return False, math.inf, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    return True, dist, qx, qy, qz, (px - qx) / dist, (py - qy) / dist, (pz - qz) / dist


@njit(cache=True, _nrt=False, inline='always')
def closest_listed_feature_body(px, py, pz, b, feat_type, feat_index, start, stop, geo):
    """Closest of the listed candidate features of body b to the point p, in b's own frame.

    The candidates are indices into the shape tables (geo.shape_*), so that all
    bodies of one shape read the same few hundred bytes.

    The lists hold every feature that can come within reach before the next
    rebuild, so the closest feature within reach is always among them.

    One pass over the candidates keeps the best face (plane distance, the point
    projecting inside it) and the best edge interior or vertex (squared
    distance); a face wins ties against edges and vertices, an edge against a
    vertex.  Only the winner's closest point and normal are then computed.  The last
    value returned is the largest signed plane distance of the listed faces (-inf when
    none is listed): below 0, p is behind every listed face (see loop.vertex_group_contact).
    (Written as a single loop with little state on purpose: the three-loop
    version compiled to code about seven times slower.)"""
    bv = geo.shape_vertices
    bn = geo.shape_normals
    best_face = math.inf
    face = -1
    best_other2 = math.inf
    other = -1
    other_type = FEATURE_NONE
    max_plane = -math.inf
    for k in range(start, stop):
        t = feat_type[k]
        i = feat_index[k]
        if t == FEATURE_FACE:
            d = px * bn[i, 0] + py * bn[i, 1] + pz * bn[i, 2] - geo.shape_face_offset[i]
            if d > max_plane:
                max_plane = d
            if d >= 0.0 and d < best_face:
                inside = True
                for e in range(geo.shape_face_poly[i], geo.shape_face_poly[i + 1]):
                    if (px * geo.shape_face_edge_normal[e, 0] + py * geo.shape_face_edge_normal[e, 1]
                            + pz * geo.shape_face_edge_normal[e, 2]) < geo.shape_face_edge_offset[e]:
                        inside = False
                if inside:
                    best_face = d
                    face = i
        elif t == FEATURE_EDGE:
            a = geo.shape_edges[i, 0]
            q = geo.shape_edges[i, 1]
            ax, ay, az = bv[a, 0], bv[a, 1], bv[a, 2]
            ex, ey, ez = bv[q, 0] - ax, bv[q, 1] - ay, bv[q, 2] - az
            s = ((px - ax) * ex + (py - ay) * ey + (pz - az) * ez) / (ex * ex + ey * ey + ez * ez)
            if s > 0.0 and s < 1.0:
                qx = ax + s * ex - px
                qy = ay + s * ey - py
                qz = az + s * ez - pz
                d2 = qx * qx + qy * qy + qz * qz
                if d2 < best_other2:
                    best_other2 = d2
                    other = i
                    other_type = FEATURE_EDGE
        else:
            qx = bv[i, 0] - px
            qy = bv[i, 1] - py
            qz = bv[i, 2] - pz
            d2 = qx * qx + qy * qy + qz * qz
            if d2 < best_other2:
                best_other2 = d2
                other = i
                other_type = FEATURE_VERTEX
    best_other = math.sqrt(best_other2)
    tie = 1.0e-12 * geo.core_radius[b]
    ftype = FEATURE_NONE
    feat = -1
    dist = math.inf
    cx = cy = cz = nx = ny = nz = 0.0
    if face >= 0 and best_face <= best_other + tie:
        ftype = FEATURE_FACE
        feat = face
        dist = best_face
        nx, ny, nz = bn[face, 0], bn[face, 1], bn[face, 2]
        cx, cy, cz = px - dist * nx, py - dist * ny, pz - dist * nz
    elif other >= 0 and best_other > 0.0:
        ftype = other_type
        feat = other
        dist = best_other
        if other_type == FEATURE_EDGE:
            a = geo.shape_edges[other, 0]
            q = geo.shape_edges[other, 1]
            ax, ay, az = bv[a, 0], bv[a, 1], bv[a, 2]
            ex, ey, ez = bv[q, 0] - ax, bv[q, 1] - ay, bv[q, 2] - az
            s = ((px - ax) * ex + (py - ay) * ey + (pz - az) * ez) / (ex * ex + ey * ey + ez * ez)
            cx, cy, cz = ax + s * ex, ay + s * ey, az + s * ez
        else:
            cx, cy, cz = bv[other, 0], bv[other, 1], bv[other, 2]
        inv = 1.0 / best_other
        nx, ny, nz = (px - cx) * inv, (py - cy) * inv, (pz - cz) * inv
    return ftype, feat, dist, cx, cy, cz, nx, ny, nz, max_plane


@njit(cache=True, _nrt=False, inline='always')
def deep_listed_face(px, py, pz, ox, oy, oz, aligned, need_inside, feat_type, feat_index, start, stop, geo):
    """The face of a deep contact (the point p has gone through the surface of b's core):
    among the listed faces whose outward normal n has n . o >= aligned (o: the unit
    direction of the contact before, in b's own frame) and, with need_inside, onto which p
    projects inside the polygon, the one whose plane p is least behind.

    Returns (face, d): the shape-table face and p's plane distance d < 0 (overlap
    r_i + r_j - d > r_i + r_j); (-1, -inf) when p is behind no such face."""
    bn = geo.shape_normals
    best = -math.inf
    face = -1
    for k in range(start, stop):
        if feat_type[k] != FEATURE_FACE:
            continue
        i = feat_index[k]
        if bn[i, 0] * ox + bn[i, 1] * oy + bn[i, 2] * oz < aligned:
            continue
        d = px * bn[i, 0] + py * bn[i, 1] + pz * bn[i, 2] - geo.shape_face_offset[i]
        if d < 0.0 and d > best:
            inside = True
            if need_inside:
                for e in range(geo.shape_face_poly[i], geo.shape_face_poly[i + 1]):
                    if (px * geo.shape_face_edge_normal[e, 0] + py * geo.shape_face_edge_normal[e, 1]
                            + pz * geo.shape_face_edge_normal[e, 2]) < geo.shape_face_edge_offset[e]:
                        inside = False
            if inside:
                best = d
                face = i
    return face, best


@njit(cache=True, inline="always", _nrt=False)
def vertex_kind(ftype):
    if ftype == FEATURE_FACE:
        return KIND_VERTEX_FACE
    if ftype == FEATURE_EDGE:
        return KIND_VERTEX_EDGE
    if ftype == FEATURE_VERTEX:
        return KIND_VERTEX_VERTEX
    return KIND_NONE


@njit(cache=True, inline="always", _nrt=False)
def edge_pair_endpoints(ea, eb, geo, wv):
    """The world endpoints (p, q) of edge ea, then those of edge eb: 12 coordinates."""
    a0 = geo.edges[ea, 0]
    a1 = geo.edges[ea, 1]
    b0 = geo.edges[eb, 0]
    b1 = geo.edges[eb, 1]
    return (wv[a0, 0], wv[a0, 1], wv[a0, 2], wv[a1, 0], wv[a1, 1], wv[a1, 2],
            wv[b0, 0], wv[b0, 1], wv[b0, 2], wv[b1, 0], wv[b1, 1], wv[b1, 2])


@njit(cache=True, inline="always", _nrt=False)
def edge_edge_contact(ea, eb, geo, wv):
    """(ok, distance, point on ea, point on eb) for strictly interior, non-parallel closest points."""
    pax, pay, paz, qax, qay, qaz, pbx, pby, pbz, qbx, qby, qbz = edge_pair_endpoints(ea, eb, geo, wv)
    d1x, d1y, d1z = qax - pax, qay - pay, qaz - paz
    d2x, d2y, d2z = qbx - pbx, qby - pby, qbz - pbz
    rx, ry, rz = pax - pbx, pay - pby, paz - pbz
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    b = d1x * d2x + d1y * d2y + d1z * d2z
    c = d1x * rx + d1y * ry + d1z * rz
    f = d2x * rx + d2y * ry + d2z * rz
    denom = a * e - b * b
    if denom <= PARALLEL_TOL * a * e:
        return False, math.inf, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    s = (b * f - c * e) / denom
    t = (a * f - b * c) / denom
    if s <= 0.0 or s >= 1.0 or t <= 0.0 or t >= 1.0:
        return False, math.inf, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    ax, ay, az = pax + s * d1x, pay + s * d1y, paz + s * d1z
    bx, by, bz = pbx + t * d2x, pby + t * d2y, pbz + t * d2z
    dist = math.sqrt((ax - bx) ** 2 + (ay - by) ** 2 + (az - bz) ** 2)
    if dist <= 0.0:
        return False, math.inf, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    return True, dist, ax, ay, az, bx, by, bz


# --------------------------------------------------------------------------- distance bounds
# Lower bounds on how far a contact group is from touching, for skipping groups that cannot
# touch before the next rebuild (loop._evaluate_group).  Each is at most the true distance
# between the two cores' features, so that "bound - (how far the bodies have moved) > radii"
# proves the group apart.

@njit(cache=True, inline="always", _nrt=False)
def listed_features_distance_bound(px, py, pz, feat_type, feat_index, start, stop, geo):
    """A lower bound on the distance from the point p (in the other body's own frame) to
    the union of the listed candidate features (shape-table rows): exact for vertices and
    edges (the segment), for a face the distance to its plane combined with how far p's
    projection lies outside the polygon's most violated edge (at most the distance to
    the polygon, which is convex)."""
    bv = geo.shape_vertices
    bn = geo.shape_normals
    best2 = math.inf
    for k in range(start, stop):
        t = feat_type[k]
        i = feat_index[k]
        if t == FEATURE_FACE:
            d = px * bn[i, 0] + py * bn[i, 1] + pz * bn[i, 2] - geo.shape_face_offset[i]
            out = 0.0
            for e in range(geo.shape_face_poly[i], geo.shape_face_poly[i + 1]):
                v = geo.shape_face_edge_offset[e] - (px * geo.shape_face_edge_normal[e, 0]
                                                     + py * geo.shape_face_edge_normal[e, 1]
                                                     + pz * geo.shape_face_edge_normal[e, 2])
                if v > out:
                    out = v
            d2 = d * d + out * out
        elif t == FEATURE_EDGE:
            a = geo.shape_edges[i, 0]
            q = geo.shape_edges[i, 1]
            ax, ay, az = bv[a, 0], bv[a, 1], bv[a, 2]
            ex, ey, ez = bv[q, 0] - ax, bv[q, 1] - ay, bv[q, 2] - az
            s = ((px - ax) * ex + (py - ay) * ey + (pz - az) * ez) / (ex * ex + ey * ey + ez * ez)
            s = min(1.0, max(0.0, s))
            qx = ax + s * ex - px
            qy = ay + s * ey - py
            qz = az + s * ez - pz
            d2 = qx * qx + qy * qy + qz * qz
        else:
            qx = bv[i, 0] - px
            qy = bv[i, 1] - py
            qz = bv[i, 2] - pz
            d2 = qx * qx + qy * qy + qz * qz
        if d2 < best2:
            best2 = d2
    return math.sqrt(best2)


@njit(cache=True, inline="always", _nrt=False)
def segment_distance(ea, eb, geo, wv):
    """Distance between the edges ea and eb as segments (world vertices wv)."""
    pax, pay, paz, qax, qay, qaz, pbx, pby, pbz, qbx, qby, qbz = edge_pair_endpoints(ea, eb, geo, wv)
    return math.sqrt(segment_distance2(pax, pay, paz, qax, qay, qaz, pbx, pby, pbz, qbx, qby, qbz))


#: edges closer to parallel than this (sine of their angle) get no interior margin: the
#: bound falls as the sine squared, and the closest points are ill-conditioned there
MARGIN_MIN_SIN = 0.05


@njit(cache=True, inline="always", _nrt=False)
def _side_margin(x0, x1, p, m, q, r, k_rot, pad):
    """Part of edge_interior_margin (points and vectors as 3-tuples): the endpoints x0, x1
    of one edge against the plane
    through the other edge [q, r] with unit normal m.  When both are on one side (the
    closest points cannot be interior to the first edge), the travel D below which
    neither crosses: min over the endpoints of (h - pad) / (1 + k_rot |x - p|), h the
    plane distance and p the point of [q, r] closest to x; 0 when they are on both
    sides or within pad of the plane."""
    x0x, x0y, x0z = x0
    x1x, x1y, x1z = x1
    px, py, pz = p
    mx, my, mz = m
    qx, qy, qz = q
    rx, ry, rz = r
    h0 = (x0x - px) * mx + (x0y - py) * my + (x0z - pz) * mz
    h1 = (x1x - px) * mx + (x1y - py) * my + (x1z - pz) * mz
    if h0 < 0.0 and h1 < 0.0:
        h0 = -h0
        h1 = -h1
    elif h0 < 0.0 or h1 < 0.0:
        return 0.0
    out = math.inf
    for k in range(2):
        hx, hy, hz, h = (x0x, x0y, x0z, h0) if k == 0 else (x1x, x1y, x1z, h1)
        if h <= pad:
            return 0.0
        t = closest_on_segment(hx, hy, hz, qx, qy, qz, rx, ry, rz)
        ex = hx - (qx + t * (rx - qx))
        ey = hy - (qy + t * (ry - qy))
        ez = hz - (qz + t * (rz - qz))
        out = min(out, (h - pad) / (1.0 + k_rot * math.sqrt(ex * ex + ey * ey + ez * ez)))
    return out


@njit(cache=True, inline="always", _nrt=False)
def edge_interior_margin(ea, eb, geo, wv):
    """A travel D (the growth of the pair's odometer: the endpoints' displacements once
    a common translation is taken out, summed over the two bodies) below which the
    closest points of the edges ea and eb cannot become interior to both (so that the
    edge-edge group reports no contact whatever the distance); 0 when they may be
    interior now or soon, or the edges are near parallel.  docs/physics.md, "Work
    skipped", gives the proof: for non-parallel lines the closest point of ea is interior
    iff ea's endpoints lie strictly on both sides of the plane through eb and the common
    normal (and symmetrically); an endpoint x at distance h from that plane cannot cross
    it while D (1 + 8 W |x - p| / sin(theta)) < h, W = 1/|ea| + 1/|eb|, p the point of eb
    closest to x, as long as D <= sin(theta) / (4 W) (the sine of the edges' angle stays
    above half its value).  A pad of 1e-9 of the edge lengths keeps the rounding of the
    later evaluation on the proven side."""
    pax, pay, paz, qax, qay, qaz, pbx, pby, pbz, qbx, qby, qbz = edge_pair_endpoints(ea, eb, geo, wv)
    la = math.sqrt((qax - pax) ** 2 + (qay - pay) ** 2 + (qaz - paz) ** 2)
    lb = math.sqrt((qbx - pbx) ** 2 + (qby - pby) ** 2 + (qbz - pbz) ** 2)
    if la <= 0.0 or lb <= 0.0:
        return 0.0
    ux, uy, uz = (qax - pax) / la, (qay - pay) / la, (qaz - paz) / la
    vx, vy, vz = (qbx - pbx) / lb, (qby - pby) / lb, (qbz - pbz) / lb
    nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
    sin = math.sqrt(nx * nx + ny * ny + nz * nz)
    if sin < MARGIN_MIN_SIN:
        return 0.0
    cos = ux * vx + uy * vy + uz * vz
    w = 1.0 / la + 1.0 / lb
    k_rot = 8.0 * w / sin
    pad = 1.0e-9 * (la + lb)
    # the plane through eb and the common normal: unit normal (u - cos v) / sin
    pa, qa, pb, qb = (pax, pay, paz), (qax, qay, qaz), (pbx, pby, pbz), (qbx, qby, qbz)
    margin = _side_margin(pa, qa, pb, ((ux - cos * vx) / sin, (uy - cos * vy) / sin, (uz - cos * vz) / sin),
                          pb, qb, k_rot, pad)
    margin = max(margin, _side_margin(pb, qb, pa, ((vx - cos * ux) / sin, (vy - cos * uy) / sin,
                                                   (vz - cos * uz) / sin), pa, qa, k_rot, pad))
    return min(margin, sin / (4.0 * w))


# --------------------------------------------------------------------------- contact groups now
# The narrow phase of one contact group at the current positions: what loop._evaluate_group
# hands to the contact law.  Each returns (kind, overlap, point, normal, gap, lost); kind 0
# when apart.  Each is inlined at a single call site (compile time grows faster than the
# code inlined; docs/physics.md, "Where the model lives").

@njit(cache=True, _nrt=False, inline='always')
def edge_group_contact(c, g, geo, wv, useful_gap):
    """Edge-edge group g now: (kind, overlap, point, normal, gap, lost, material), kind 0 when
    apart; material: that of the feature of j touched when j is a terrain surface (its
    triangles may differ), else -1 (j's own).

    gap: when apart, a relative travel of the two bodies (the growth of the pair's
    odometer, loop._apart_limit) below which the group stays apart, if it exceeds
    useful_gap, else -inf (not worth computing: the group cannot be skipped); -inf when
    touching.  It is the distance between the two swept edges (a lower bound: segment
    distance minus the radii), or, for edges within reach whose closest points are not
    interior, the travel before they can become interior (edge_interior_margin),
    whichever is larger.

    Deep contacts (docs/physics.md): when the edges were touching and their closest
    points now lie on the other side of each other (the direction from eb to ea opposes
    the previous normal), the edges have passed through each other: the contact goes
    on with the previous side, overlap r_i + r_j + distance.  lost: a contact deeper
    than r_i + r_j opened (its closest points left the edges' interiors)."""
    ri = geo.radius[c.body_i[g]]
    rj = geo.radius[c.body_j[g]]
    rsum = ri + rj
    ok, dist, ax, ay, az, bx, by, bz = edge_edge_contact(c.vertex[g], c.other[g], geo, wv)
    through = ok and c.kind[g] != KIND_NONE and ((ax - bx) * c.normal[g, 0] + (ay - by) * c.normal[g, 1]
                                                 + (az - bz) * c.normal[g, 2]) < 0.0
    if ok and geo.body_mesh[c.body_j[g]] >= 0:
        # a terrain surface's crest: only along directions leaning away from its triangles
        s = -1.0 / dist if through else 1.0 / dist
        ok = surface_edge_accepts(c.other[g], s * (ax - bx), s * (ay - by), s * (az - bz), geo, wv)
        through = through and ok
    if through:
        # passed through each other: the previous side, overlap r_i + r_j + distance
        nx, ny, nz = (bx - ax) / dist, (by - ay) / dist, (bz - az) / dist
        h = rsum + dist
    elif not ok or dist >= rsum:
        if ok:
            gap = dist - rsum        # interior closest points: the segment distance itself
        else:
            gap = segment_distance(c.vertex[g], c.other[g], geo, wv) - rsum
            if gap <= useful_gap:
                # within reach but the closest points are not interior (a corner against
                # an edge: the vertex groups carry it): apart until they can become interior
                gap = max(gap, edge_interior_margin(c.vertex[g], c.other[g], geo, wv))
        if gap <= useful_gap:
            gap = -math.inf
        lost = c.kind[g] != KIND_NONE and c.overlap[g] > rsum
        return KIND_NONE, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, gap, lost, -1
    else:
        nx, ny, nz = (ax - bx) / dist, (ay - by) / dist, (az - bz) / dist
        h = rsum - dist
    return (KIND_EDGE_EDGE, h,
            0.5 * ((ax - ri * nx) + (bx + rj * nx)), 0.5 * ((ay - ri * ny) + (by + rj * ny)),
            0.5 * ((az - ri * nz) + (bz + rj * nz)), nx, ny, nz, -math.inf, False,
            surface_material(geo, c.body_j[g], FEATURE_EDGE, c.other[g] - geo.edge_start[c.body_j[g]]
                             + geo.shape_edge_start[geo.shape_index[c.body_j[g]]]))


@njit(cache=True, inline="always", _nrt=False)
def _in_vertex_region(v, px, py, pz, geo, wv):
    """True when p lies in the Voronoi region of the convex core's vertex v:
    (p - v) . (u - v) <= 0 for every vertex u joined to v by an edge."""
    vx, vy, vz = wv[v, 0], wv[v, 1], wv[v, 2]
    for k in range(geo.vertex_nbr_start[v], geo.vertex_nbr_start[v + 1]):
        u = geo.vertex_nbr[k]
        if (px - vx) * (wv[u, 0] - vx) + (py - vy) * (wv[u, 1] - vy) + (pz - vz) * (wv[u, 2] - vz) > 0.0:
            return False
    return True


@njit(cache=True, inline="always", _nrt=False)
def surface_material(geo, j, ftype, feat):
    """The material of feature feat (a shape-table row of type ftype) of body j when j is
    a terrain surface: its triangle's, an edge's or vertex's lowest triangle's; -1 for
    any other body (the body's material)."""
    if geo.body_mesh[j] < 0:
        return -1
    if ftype == FEATURE_FACE:
        return geo.shape_face_material[feat]
    if ftype == FEATURE_EDGE:
        return geo.shape_face_material[geo.shape_edge_face[feat, 0]]
    return geo.shape_face_material[geo.shape_vertex_face[feat]]




@njit(cache=True, inline="always", _nrt=False)
def surface_vertex_accepts(w, nx, ny, nz, geo, wv):
    """Whether a terrain surface's vertex w may touch a face of another body along n (the
    unit direction from the surface to the other body): w is then the surface's extreme
    point along n, (u - w) . n <= 0 for its neighbours u (mesh_body)."""
    wx, wy, wz = wv[w, 0], wv[w, 1], wv[w, 2]
    for k in range(geo.vertex_nbr_start[w], geo.vertex_nbr_start[w + 1]):
        u = geo.vertex_nbr[k]
        dx, dy, dz = wv[u, 0] - wx, wv[u, 1] - wy, wv[u, 2] - wz
        if dx * nx + dy * ny + dz * nz > CONE_TOLERANCE * math.sqrt(dx * dx + dy * dy + dz * dz):
            return False
    return True


@njit(cache=True, inline="always", _nrt=False)
def surface_edge_accepts(e, nx, ny, nz, geo, wv):
    """Whether a terrain surface's crest edge e may touch an edge of another body along n
    (unit, from the surface to the other body, perpendicular to e): n leans away from both
    triangles of the edge, (o - a) . n <= 0 for the vertex o of each off the edge."""
    a = geo.edges[e, 0]
    for k in range(2):
        o = geo.edge_opposite[e, k]
        if o >= 0:
            dx, dy, dz = wv[o, 0] - wv[a, 0], wv[o, 1] - wv[a, 1], wv[o, 2] - wv[a, 2]
            if dx * nx + dy * ny + dz * nz > CONE_TOLERANCE * math.sqrt(dx * dx + dy * dy + dz * dz):
                return False
    return True


#: deep contacts: the faces that may carry on a contact are those whose normal is within
#: 60 degrees of the contact's previous normal (cos 60 = 0.5; see vertex_group_contact)
DEEP_ALIGNED = 0.5


@njit(cache=True, _nrt=False, inline='always')
def vertex_group_contact(c, feats, g, geo, wv, pos, rot, useful_gap):
    """Vertex group g now: (kind, overlap, point, normal, gap, lost, material), kind 0 when
    apart; material as for edge_group_contact.

    gap: when apart, a lower bound on the distance from the swept vertex to the listed
    features (listed_features_distance_bound minus the radii) if the closest feature's
    distance leaves room for it to exceed useful_gap, else -inf; -inf when touching.

    Deep contacts (the vertex has gone through the surface of the other core; docs/physics.md):
    * the group was touching and now the closest listed feature is out of reach, or the
      direction from it to the vertex opposes the previous normal (the vertex crossed
      it: a thin plate's mid-plane, an edge), or the vertex is inside the other (closed)
      core: the contact goes on with the listed face, within 60 degrees of the previous
      normal, whose plane the vertex is least behind (for an open core such as a
      rectangle, a face the vertex projects into): overlap r_i + r_j - d, d < 0 the
      plane distance.  None found: the contact opens, and lost is True when it had to
      go on (the vertex crossed a feature or is inside, or the overlap was beyond
      r_i + r_j): the model cannot follow it;
    * a new contact (no history) of a vertex inside the other closed core, reported by
      an edge or vertex within reach: the listed face whose plane it is least behind.
    A vertex is inside a closed core when some listed edge or vertex is within reach and
    it is behind every listed face (with the lists' guarantee, a vertex outside within
    r_i + r_j of the core is in front of a listed face).  Apart groups (the skipped
    ones included) report no contact unless a listed feature is within r_i + r_j, as
    before, so the gap bounds of the skipping stay valid; touching groups are never
    skipped."""
    i = c.body_i[g]
    j = c.body_j[g]
    ri = geo.radius[i]
    rj = geo.radius[j]
    rsum = ri + rj
    side = c.side[g]
    v = c.vertex[g]
    px, py, pz = wv[v, 0], wv[v, 1], wv[v, 2]
    other = j if side == SIDE_VERTEX_OF_I else i
    # the vertex in the other body's frame: the features there are static
    r00, r01, r02 = rot[other, 0, 0], rot[other, 0, 1], rot[other, 0, 2]
    r10, r11, r12 = rot[other, 1, 0], rot[other, 1, 1], rot[other, 1, 2]
    r20, r21, r22 = rot[other, 2, 0], rot[other, 2, 1], rot[other, 2, 2]
    dx, dy, dz = px - pos[other, 0], py - pos[other, 1], pz - pos[other, 2]
    bx = r00 * dx + r10 * dy + r20 * dz
    by = r01 * dx + r11 * dy + r21 * dz
    bz = r02 * dx + r12 * dy + r22 * dz
    start = c.feat_start[g]
    stop = c.feat_stop[g]
    ftype, feat, dist, cbx, cby, cbz, nbx, nby, nbz, max_plane = closest_listed_feature_body(
        bx, by, bz, other, feats.ftype, feats.findex, start, stop, geo)
    touching = c.kind[g] != KIND_NONE
    # the previous direction from the other core to the vertex (world)
    sgn = 1.0 if side == SIDE_VERTEX_OF_I else -1.0
    ox, oy, oz = sgn * c.normal[g, 0], sgn * c.normal[g, 1], sgn * c.normal[g, 2]
    found = ftype != FEATURE_NONE and dist < rsum
    inside = (found and ftype != FEATURE_FACE and geo.body_closed[other]
              and max_plane < 0.0 and max_plane > -math.inf)
    # a touching vertex now out of reach went through the surface, unless it is in front of
    # a listed face of a closed (convex) core: it is then outside the core, and the
    # contact simply opened (on a polyhedron whose faces are less than 60 degrees apart it
    # would otherwise be carried onto a neighbouring face it is behind, deeper than r_i + r_j)
    deep = inside or (touching and not found and not (geo.body_closed[other] and max_plane >= 0.0))
    nx = ny = nz = 0.0
    if not deep:
        nx = r00 * nbx + r01 * nby + r02 * nbz
        ny = r10 * nbx + r11 * nby + r12 * nbz
        nz = r20 * nbx + r21 * nby + r22 * nbz
        deep = touching and nx * ox + ny * oy + nz * oz <= 0.0      # crossed the feature
    apart = not deep and not found
    lost = False
    if deep:
        # the face to carry on: a touching contact's within DEEP_ALIGNED of its previous
        # direction (in the other body's frame), a new contact's any listed face
        obx = oby = obz = 0.0
        aligned = -math.inf
        need_inside = False
        if touching:
            obx = r00 * ox + r10 * oy + r20 * oz
            oby = r01 * ox + r11 * oy + r21 * oz
            obz = r02 * ox + r12 * oy + r22 * oz
            aligned = DEEP_ALIGNED
            need_inside = not geo.body_closed[other]
        face, d = deep_listed_face(bx, by, bz, obx, oby, obz, aligned, need_inside,
                                   feats.ftype, feats.findex, start, stop, geo)
        if face < 0:
            if found:
                # crossed a feature or inside, with no face to carry on: the model cannot follow
                return KIND_NONE, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -math.inf, touching, -1
            apart = True
            lost = touching and c.overlap[g] > rsum
        else:
            bn = geo.shape_normals
            ftype = FEATURE_FACE
            feat = face
            dist = d
            nbx, nby, nbz = bn[face, 0], bn[face, 1], bn[face, 2]
            cbx, cby, cbz = bx - d * nbx, by - d * nby, bz - d * nbz
            nx = r00 * nbx + r01 * nby + r02 * nbz
            ny = r10 * nbx + r11 * nby + r12 * nbz
            nz = r20 * nbx + r21 * nby + r22 * nbz
    if apart:
        return KIND_NONE, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, _vertex_gap(
            bx, by, bz, feats, start, stop, geo, dist, rsum, useful_gap), lost, -1
    cx = pos[other, 0] + r00 * cbx + r01 * cby + r02 * cbz
    cy = pos[other, 1] + r10 * cbx + r11 * cby + r12 * cbz
    cz = pos[other, 2] + r20 * cbx + r21 * cby + r22 * cbz
    if ftype == FEATURE_VERTEX:
        # vertex-vertex is counted once (from the vertex of i), and only between
        # vertices that are each other's closest feature (feat: a shape-table vertex)
        w = feat - geo.shape_vert_start[geo.shape_index[other]] + geo.vert_start[other]
        if side != SIDE_VERTEX_OF_I or not _in_vertex_region(v, wv[w, 0], wv[w, 1], wv[w, 2],
                                                             geo, wv):
            # within reach but counted elsewhere: never skipped
            return KIND_NONE, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -math.inf, False, -1
    if side == SIDE_VERTEX_OF_J and geo.body_mesh[j] >= 0 and not surface_vertex_accepts(v, -nx, -ny, -nz, geo, wv):
        # a terrain surface's corner touches a face only where it is the surface's extreme
        # point along the contact normal: within reach but not a contact, never skipped
        return KIND_NONE, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -math.inf, False, -1
    kind = vertex_kind(ftype)
    if side == SIDE_VERTEX_OF_I:
        # n from j's core to the vertex of i
        return (kind, rsum - dist, 0.5 * ((px - ri * nx) + (cx + rj * nx)),
                0.5 * ((py - ri * ny) + (cy + rj * ny)), 0.5 * ((pz - ri * nz) + (cz + rj * nz)),
                nx, ny, nz, -math.inf, False, surface_material(geo, j, ftype, feat))
    # vertex of j: n points from i's core to it; the contact normal (j -> i) is -n
    return (kind, rsum - dist, 0.5 * ((cx + ri * nx) + (px - rj * nx)),
            0.5 * ((cy + ri * ny) + (py - rj * ny)), 0.5 * ((cz + ri * nz) + (pz - rj * nz)),
            -nx, -ny, -nz, -math.inf, False,
            surface_material(geo, j, FEATURE_VERTEX, v - geo.vert_start[j] + geo.shape_vert_start[geo.shape_index[j]]))


@njit(cache=True, _nrt=False, inline='always')
def _vertex_gap(bx, by, bz, feats, start, stop, geo, dist, rsum, useful_gap):
    """The gap bound of an apart vertex group (see vertex_group_contact); dist is the
    closest listed feature's distance (inf when none reports one), an upper bound on
    the lower bound, so the bound is computed only when it may exceed useful_gap."""
    if dist - rsum <= useful_gap:
        return -math.inf
    gap = listed_features_distance_bound(bx, by, bz, feats.ftype, feats.findex, start, stop, geo) - rsum
    return gap if gap > useful_gap else -math.inf
