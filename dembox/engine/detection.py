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
other body) keeps one force history.  The Verlet lists (neighbors.py) give
each group the few features of the other body that can come within reach
before the next rebuild; only those are tested each step.

The normal points from j to i; the contact point is the middle of the overlap
along the normal; the overlap is r_i + r_j - distance.
"""
import math

from numba import njit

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
def segment_segment_distance2(p1x, p1y, p1z, q1x, q1y, q1z, p2x, p2y, p2z, q2x, q2y, q2z):
    """Squared distance between segments [p1, q1] and [p2, q2] (closest points clamped)."""
    d1x, d1y, d1z = q1x - p1x, q1y - p1y, q1z - p1z
    d2x, d2y, d2z = q2x - p2x, q2y - p2y, q2z - p2z
    rx, ry, rz = p1x - p2x, p1y - p2y, p1z - p2z
    a = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    f = d2x * rx + d2y * ry + d2z * rz
    c = d1x * rx + d1y * ry + d1z * rz
    b = d1x * d2x + d1y * d2y + d1z * d2z
    denom = a * e - b * b
    s = 0.0
    if denom > 1e-300:
        s = min(1.0, max(0.0, (b * f - c * e) / denom))
    t = (b * s + f) / e if e > 0.0 else 0.0
    if t < 0.0:
        t = 0.0
        s = min(1.0, max(0.0, -c / a)) if a > 0.0 else 0.0
    elif t > 1.0:
        t = 1.0
        s = min(1.0, max(0.0, (b - c) / a)) if a > 0.0 else 0.0
    x = p1x + s * d1x - p2x - t * d2x
    y = p1y + s * d1y - p2y - t * d2y
    z = p1z + s * d1z - p2z - t * d2z
    return x * x + y * y + z * z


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
    """Distance between the edges ea and eb as segments (world vertices wv): the clamped
    closest points of two segments (parallel ones included)."""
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
    s = 0.0
    if denom > 1.0e-12 * a * e:
        s = min(1.0, max(0.0, (b * f - c * e) / denom))
    t = (b * s + f) / e
    if t < 0.0:
        t = 0.0
        s = min(1.0, max(0.0, -c / a))
    elif t > 1.0:
        t = 1.0
        s = min(1.0, max(0.0, (b - c) / a))
    dx = pax + s * d1x - (pbx + t * d2x)
    dy = pay + s * d1y - (pby + t * d2y)
    dz = paz + s * d1z - (pbz + t * d2z)
    return math.sqrt(dx * dx + dy * dy + dz * dz)


#: edges closer to parallel than this (sine of their angle) get no interior margin: the
#: bound falls as the sine squared, and the closest points are ill-conditioned there
MARGIN_MIN_SIN = 0.05


@njit(cache=True, inline="always", _nrt=False)
def _side_margin(x0x, x0y, x0z, x1x, x1y, x1z, px, py, pz, mx, my, mz, qx, qy, qz, rx, ry, rz,
                 k_rot, pad):
    """Part of edge_interior_margin: the endpoints x0, x1 of one edge against the plane
    through the other edge [q, r] with unit normal m.  When both are on one side (the
    closest points cannot be interior to the first edge), the travel D below which
    neither crosses: min over the endpoints of (h - pad) / (1 + k_rot |x - p|), h the
    plane distance and p the point of [q, r] closest to x; 0 when they are on both
    sides or within pad of the plane."""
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
    margin = _side_margin(pax, pay, paz, qax, qay, qaz, pbx, pby, pbz, (ux - cos * vx) / sin,
                          (uy - cos * vy) / sin, (uz - cos * vz) / sin, pbx, pby, pbz, qbx, qby, qbz,
                          k_rot, pad)
    margin = max(margin, _side_margin(pbx, pby, pbz, qbx, qby, qbz, pax, pay, paz, (vx - cos * ux) / sin,
                                      (vy - cos * uy) / sin, (vz - cos * uz) / sin, pax, pay, paz,
                                      qax, qay, qaz, k_rot, pad))
    return min(margin, sin / (4.0 * w))
