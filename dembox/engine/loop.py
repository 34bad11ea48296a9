"""The time-step loop: velocity-Verlet for translation, the quaternion scheme of
the paper's Appendix A for rotation (Eqs. 9-13).

One step from t to t + dt, for each free body:
1. v_half = v + a dt / 2;  r += v_half dt                       (Eq. 7)
2. q += q' dt + q'' dt^2 / 2, then normalised, with
   q' = w * q / 2 and q'' = w' * q / 2 + w * w * q / 4           (Eqs. 9-12)
3. L_half = L + M dt / 2 (world angular momentum, L = R I* R^T w)
4. contact forces at the new positions with the mean velocities between t and
   t + dt (v_half and w_half = R I*^-1 R^T L_half), as the paper prescribes;
5. a = F / m + g;  v = v_half + a dt / 2;  L = L_half + M dt / 2;
   w = R I*^-1 R^T L and w'* from Euler's equations in the body frame (Eq. 13).

Step 5 is the trapezoidal rule of Eq. 9 applied to Euler's equations written in
their conservative form d(R I* R^T w)/dt = M; it keeps the total angular
momentum of colliding bodies exact to rounding, which the paper's update of w
itself does not.

Parallel and deterministic: bodies and contact groups are processed with
numba.prange (in fixed chunks), each writing only its own slots; the forces on a body are summed
over its contact groups in a fixed order (its pair blocks in increasing order,
model.Pairs), so results do not depend on the number of threads.
"""
import math

import numpy as np
from numba import njit, prange

from .contact_law import normal_elastic_energy, normal_force
from .detection import (FEATURE_FACE, FEATURE_NONE, FEATURE_VERTEX, KIND_EDGE_EDGE, KIND_NONE,
                        SIDE_EDGE_EDGE, SIDE_VERTEX_OF_I, closest_listed_feature_body, deep_listed_face,
                        edge_edge_contact, edge_interior_margin, listed_features_distance_bound,
                        segment_distance, vertex_kind)
from .geometry import quat_multiply, quat_to_matrix_into
from .neighbors import odometer_limit

STATUS_OK = 0
STATUS_REBUILD = 1
STATUS_NONFINITE = 2
STATUS_LOST_CONTACT = 3     # a deep contact could not be followed (vertex_group_contact)

# per-body flags (nonzero stops the run)
FLAG_NONFINITE = 1
FLAG_LOST = 2

# global energy accumulator slots (J), fed by the contact groups that disappear at rebuilds
E_DISS_NORMAL_BB = 0
E_DISS_NORMAL_BS = 1
E_DISS_FRICTION_BB = 2
E_DISS_FRICTION_BS = 3
E_ADDED_HANDOVER_BB = 4
E_ADDED_HANDOVER_BS = 5
N_ENERGY_ACC = 6

#: a new contact is a take-over (an opening a hand-back) when its overlap (its previous one)
#: exceeds the bound on the step's relative displacement by this relative and absolute pad
#: (m): the rounding of the positions
HANDOVER_REL_PAD = 1.0e-9
HANDOVER_ABS_PAD = 1.0e-12


@njit(cache=True, _nrt=False, inline='always')
def advanced_quat(q, w, wd, dt):
    """q + q' dt + q'' dt^2 / 2, normalised (Eqs. 9-11), with world w and w'."""
    a0, a1, a2, a3 = quat_multiply(0.0, w[0], w[1], w[2], q[0], q[1], q[2], q[3])
    c0, c1, c2, c3 = quat_multiply(0.0, w[0], w[1], w[2], a0, a1, a2, a3)
    d0, d1, d2, d3 = quat_multiply(0.0, wd[0], wd[1], wd[2], q[0], q[1], q[2], q[3])
    h1 = 0.5 * dt
    h2 = 0.5 * dt * dt
    n0 = q[0] + h1 * a0 + h2 * (0.5 * d0 + 0.25 * c0)
    n1 = q[1] + h1 * a1 + h2 * (0.5 * d1 + 0.25 * c1)
    n2 = q[2] + h1 * a2 + h2 * (0.5 * d2 + 0.25 * c2)
    n3 = q[3] + h1 * a3 + h2 * (0.5 * d3 + 0.25 * c3)
    inv = 1.0 / math.sqrt(n0 * n0 + n1 * n1 + n2 * n2 + n3 * n3)
    return n0 * inv, n1 * inv, n2 * inv, n3 * inv


@njit(cache=True, _nrt=False, inline='always')
def _body_geometry(geo, st, b):
    quat_to_matrix_into(st.quat[b], st.rot[b])
    R = st.rot[b]
    s = geo.shape_index[b]
    sv = geo.shape_vert_start[s] - geo.vert_start[b]      # body vertex v is shape vertex sv + v
    sf = geo.shape_face_start[s] - geo.face_start[b]
    for v in range(geo.vert_start[b], geo.vert_start[b + 1]):
        x, y, z = geo.shape_vertices[sv + v, 0], geo.shape_vertices[sv + v, 1], geo.shape_vertices[sv + v, 2]
        for k in range(3):
            st.world_vertices[v, k] = st.pos[b, k] + R[k, 0] * x + R[k, 1] * y + R[k, 2] * z
    for f in range(geo.face_start[b], geo.face_start[b + 1]):
        x, y, z = geo.shape_normals[sf + f, 0], geo.shape_normals[sf + f, 1], geo.shape_normals[sf + f, 2]
        for k in range(3):
            st.world_normals[f, k] = R[k, 0] * x + R[k, 1] * y + R[k, 2] * z


@njit(cache=True, _nrt=False)
def _geometry_range(geo, st, start, stop):
    for b in range(start, stop):
        _body_geometry(geo, st, b)


@njit(cache=True, parallel=True, _nrt=False)
def update_world_geometry(geo, st, first, last):
    """Rotation matrices, world vertices and face normals of bodies first..last-1."""
    n = last - first
    for k in prange(n_chunks(n)):
        _geometry_range(geo, st, first + k * CHUNK, first + min(n, (k + 1) * CHUNK))


@njit(cache=True, _nrt=False, inline='always')
def angular_velocity_from_momentum(geo, st, b, lx, ly, lz):
    """w = R I*^-1 R^T L for body b (world frame)."""
    R = st.rot[b]
    bx = (R[0, 0] * lx + R[1, 0] * ly + R[2, 0] * lz) * geo.inv_inertia[b, 0]
    by = (R[0, 1] * lx + R[1, 1] * ly + R[2, 1] * lz) * geo.inv_inertia[b, 1]
    bz = (R[0, 2] * lx + R[1, 2] * ly + R[2, 2] * lz) * geo.inv_inertia[b, 2]
    return (R[0, 0] * bx + R[0, 1] * by + R[0, 2] * bz,
            R[1, 0] * bx + R[1, 1] * by + R[1, 2] * bz,
            R[2, 0] * bx + R[2, 1] * by + R[2, 2] * bz)


@njit(cache=True, _nrt=False, inline='always')
def euler_angular_acceleration(geo, st, b):
    """w' (world) from Euler's equations in the body frame (Eq. 13), with st.angvel and st.torque."""
    R = st.rot[b]
    w = st.angvel[b]
    m = st.torque[b]
    w1 = R[0, 0] * w[0] + R[1, 0] * w[1] + R[2, 0] * w[2]
    w2 = R[0, 1] * w[0] + R[1, 1] * w[1] + R[2, 1] * w[2]
    w3 = R[0, 2] * w[0] + R[1, 2] * w[1] + R[2, 2] * w[2]
    m1 = R[0, 0] * m[0] + R[1, 0] * m[1] + R[2, 0] * m[2]
    m2 = R[0, 1] * m[0] + R[1, 1] * m[1] + R[2, 1] * m[2]
    m3 = R[0, 2] * m[0] + R[1, 2] * m[1] + R[2, 2] * m[2]
    i1, i2, i3 = geo.inertia[b, 0], geo.inertia[b, 1], geo.inertia[b, 2]
    d1 = (m1 - (i3 - i2) * w2 * w3) / i1
    d2 = (m2 - (i1 - i3) * w3 * w1) / i2
    d3 = (m3 - (i2 - i1) * w1 * w2) / i3
    st.angacc[b, 0] = R[0, 0] * d1 + R[0, 1] * d2 + R[0, 2] * d3
    st.angacc[b, 1] = R[1, 0] * d1 + R[1, 1] * d2 + R[1, 2] * d3
    st.angacc[b, 2] = R[2, 0] * d1 + R[2, 1] * d2 + R[2, 2] * d3


# How the kernels are laid out (numba 0.60-0.68 pitfalls):
# * inside prange loops, writes through a namedtuple's array attribute
#   (st.vel[b] = ...) are lost, also when the writing function is inlined into
#   the loop body;
# * a call that passes the namedtuples to a function that is not inlined costs
#   hundreds of register/stack moves (every array is several words) and, with
#   reference counting, an atomic incref/decref per array.
# So each kernel splits its items into fixed chunks of CHUNK; the prange loop
# calls one (not inlined) range function per chunk, in which the per-item
# function is inlined.  Items are independent, so the chunking does not change
# any result.  The kernels allocate nothing and run without reference counting
# (_nrt=False).  parallel=False runs the same range function over all items on
# the calling thread (small scenes: no thread start-up cost).

CHUNK = 64


@njit(cache=True, _nrt=False, inline='always')
def n_chunks(n):
    return (n + CHUNK - 1) // CHUNK


@njit(cache=True, _nrt=False)
def _drift_range(geo, st, dt, start, stop):
    for b in range(start, stop):
        _drift_body(geo, st, b, dt)


@njit(cache=True, parallel=True, _nrt=False)
def drift(geo, st, dt, parallel):
    """Steps 1-3, then the world geometry and the mean angular velocity of the step."""
    n = geo.nfree
    if parallel:
        for k in prange(n_chunks(n)):
            _drift_range(geo, st, dt, k * CHUNK, min(n, (k + 1) * CHUNK))
    else:
        _drift_range(geo, st, dt, 0, n)


@njit(cache=True, _nrt=False, inline='always')
def _drift_body(geo, st, b, dt):
    for k in range(3):
        st.vel[b, k] += 0.5 * dt * st.acc[b, k]
        st.pos[b, k] += dt * st.vel[b, k]
    q0, q1, q2, q3 = advanced_quat(st.quat[b], st.angvel[b], st.angacc[b], dt)
    st.quat[b, 0] = q0
    st.quat[b, 1] = q1
    st.quat[b, 2] = q2
    st.quat[b, 3] = q3
    for k in range(3):
        st.angmom[b, k] += 0.5 * dt * st.torque[b, k]
    _body_geometry(geo, st, b)
    wx, wy, wz = angular_velocity_from_momentum(geo, st, b, st.angmom[b, 0], st.angmom[b, 1],
                                                st.angmom[b, 2])
    st.angvel_half[b, 0] = wx
    st.angvel_half[b, 1] = wy
    st.angvel_half[b, 2] = wz


@njit(cache=True, _nrt=False, inline='always')
def _open_group(c, g, law, geo, hand_back):
    """The group's contact opened: its remaining elastic energy counts as dissipated,
    the normal part as removed by the model (added_handover falls) for a hand-back (an
    opening at an overlap the step's motion cannot have undone, docs/physics.md)."""
    if c.kind[g] != KIND_NONE:
        mi = geo.material[c.body_i[g]]
        mj = geo.material[c.body_j[g]]
        elastic = normal_elastic_energy(c.overlap[g], law.kn[mi, mj], law.en2[mi, mj])
        if hand_back:
            c.added_handover[g] -= elastic
        else:
            c.diss_normal[g] += elastic
        kt = law.kt[mi, mj]
        if kt > 0.0:
            c.diss_friction[g] += (c.ft[g, 0] ** 2 + c.ft[g, 1] ** 2 + c.ft[g, 2] ** 2) / (2.0 * kt)
    c.kind[g] = KIND_NONE
    c.fn[g] = 0.0
    c.overlap[g] = 0.0
    for k in range(3):
        c.ft[g, k] = 0.0
        c.force[g, k] = 0.0


@njit(cache=True, _nrt=False, inline='always')
def edge_group_contact(c, g, geo, wv, useful_gap):
    """Edge-edge group g now: (kind, overlap, point, normal, gap, lost), kind 0 when apart.

    gap: when apart, a relative travel of the two bodies (the growth of the pair's
    odometer, _apart_limit) below which the group stays apart, if it exceeds
    useful_gap, else -inf (not worth
    computing: the group cannot be skipped); -inf when touching.  It is the distance
    between the two swept edges (a lower bound: segment distance minus the radii), or,
    for edges within reach whose closest points are not interior, the travel before they
    can become interior (detection.edge_interior_margin), whichever is larger.

    Deep contacts (docs/physics.md): when the edges were touching and their closest
    points now lie on the other side of each other (the direction from eb to ea opposes
    the previous normal), the edges have passed through each other: the contact goes
    on with the previous side, overlap r_i + r_j + distance.  lost: a contact deeper
    than r_i + r_j opened (its closest points left the edges' interiors)."""
    ri = geo.radius[c.body_i[g]]
    rj = geo.radius[c.body_j[g]]
    rsum = ri + rj
    ok, dist, ax, ay, az, bx, by, bz = edge_edge_contact(c.vertex[g], c.other[g], geo, wv)
    if ok and c.kind[g] != KIND_NONE and ((ax - bx) * c.normal[g, 0] + (ay - by) * c.normal[g, 1]
                                          + (az - bz) * c.normal[g, 2]) < 0.0:
        nx, ny, nz = (bx - ax) / dist, (by - ay) / dist, (bz - az) / dist
        return (KIND_EDGE_EDGE, rsum + dist,
                0.5 * ((ax - ri * nx) + (bx + rj * nx)), 0.5 * ((ay - ri * ny) + (by + rj * ny)),
                0.5 * ((az - ri * nz) + (bz + rj * nz)), nx, ny, nz, -math.inf, False)
    if not ok or dist >= rsum:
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
        return KIND_NONE, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, gap, lost
    nx, ny, nz = (ax - bx) / dist, (ay - by) / dist, (az - bz) / dist
    return (KIND_EDGE_EDGE, rsum - dist,
            0.5 * ((ax - ri * nx) + (bx + rj * nx)), 0.5 * ((ay - ri * ny) + (by + rj * ny)),
            0.5 * ((az - ri * nz) + (bz + rj * nz)), nx, ny, nz, -math.inf, False)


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


#: deep contacts: the faces that may carry on a contact are those whose normal is within
#: 60 degrees of the contact's previous normal (cos 60 = 0.5; see vertex_group_contact)
DEEP_ALIGNED = 0.5


@njit(cache=True, _nrt=False, inline='always')
def vertex_group_contact(c, feats, g, geo, wv, wn, pos, rot, useful_gap):
    """Vertex group g now: (kind, overlap, point, normal, gap, lost), kind 0 when apart.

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
    ftype, feat, dist, cbx, cby, cbz, nbx, nby, nbz, max_plane = closest_listed_feature_body(
        bx, by, bz, other, feats.ftype, feats.findex, c.feat_start[g], c.feat_stop[g], geo)
    touching = c.kind[g] != KIND_NONE
    # the previous direction from the other core to the vertex (world)
    sgn = 1.0 if side == SIDE_VERTEX_OF_I else -1.0
    ox, oy, oz = sgn * c.normal[g, 0], sgn * c.normal[g, 1], sgn * c.normal[g, 2]
    found = ftype != FEATURE_NONE and dist < rsum
    inside = (found and ftype != FEATURE_FACE and geo.body_closed[other]
              and max_plane < 0.0 and max_plane > -math.inf)
    deep = inside or (touching and not found)
    if not deep:
        nx = r00 * nbx + r01 * nby + r02 * nbz
        ny = r10 * nbx + r11 * nby + r12 * nbz
        nz = r20 * nbx + r21 * nby + r22 * nbz
        deep = touching and nx * ox + ny * oy + nz * oz <= 0.0      # crossed the feature
    if deep:
        if touching:
            # the previous direction in the other body's frame
            obx = r00 * ox + r10 * oy + r20 * oz
            oby = r01 * ox + r11 * oy + r21 * oz
            obz = r02 * ox + r12 * oy + r22 * oz
            face, d = deep_listed_face(bx, by, bz, obx, oby, obz, DEEP_ALIGNED, not geo.body_closed[other],
                                       feats.ftype, feats.findex, c.feat_start[g], c.feat_stop[g], geo)
        else:
            face, d = deep_listed_face(bx, by, bz, 0.0, 0.0, 0.0, -math.inf, False,
                                       feats.ftype, feats.findex, c.feat_start[g], c.feat_stop[g], geo)
        if face < 0:
            if found:
                # crossed a feature or inside, with no face to carry on: the model cannot follow
                return KIND_NONE, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -math.inf, touching
            return KIND_NONE, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, _vertex_gap(
                bx, by, bz, feats, c.feat_start[g], c.feat_stop[g], geo, dist, rsum,
                useful_gap), touching and c.overlap[g] > rsum
        bn = geo.shape_normals
        ftype = FEATURE_FACE
        dist = d
        nbx, nby, nbz = bn[face, 0], bn[face, 1], bn[face, 2]
        cbx, cby, cbz = bx - d * nbx, by - d * nby, bz - d * nbz
        nx = r00 * nbx + r01 * nby + r02 * nbz
        ny = r10 * nbx + r11 * nby + r12 * nbz
        nz = r20 * nbx + r21 * nby + r22 * nbz
    elif not found:
        return KIND_NONE, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, _vertex_gap(
            bx, by, bz, feats, c.feat_start[g], c.feat_stop[g], geo, dist, rsum, useful_gap), False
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
            return KIND_NONE, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -math.inf, False
    kind = vertex_kind(ftype)
    if side == SIDE_VERTEX_OF_I:
        # n from j's core to the vertex of i
        return (kind, rsum - dist, 0.5 * ((px - ri * nx) + (cx + rj * nx)),
                0.5 * ((py - ri * ny) + (cy + rj * ny)), 0.5 * ((pz - ri * nz) + (cz + rj * nz)),
                nx, ny, nz, -math.inf, False)
    # vertex of j: n points from i's core to it; the contact normal (j -> i) is -n
    return (kind, rsum - dist, 0.5 * ((cx + ri * nx) + (px - rj * nx)),
            0.5 * ((cy + ri * ny) + (py - rj * ny)), 0.5 * ((cz + ri * nz) + (pz - rj * nz)),
            -nx, -ny, -nz, -math.inf, False)


@njit(cache=True, _nrt=False, inline='always')
def _vertex_gap(bx, by, bz, feats, start, stop, geo, dist, rsum, useful_gap):
    """The gap bound of an apart vertex group (see vertex_group_contact); dist is the
    closest listed feature's distance (inf when none reports one), an upper bound on
    the lower bound, so the bound is computed only when it may exceed useful_gap."""
    if dist - rsum <= useful_gap:
        return -math.inf
    gap = listed_features_distance_bound(bx, by, bz, feats.ftype, feats.findex, start, stop, geo) - rsum
    return gap if gap > useful_gap else -math.inf


#: pair blocks per chunk of the contact evaluation (about 25 groups each in a brick pile)
PAIR_CHUNK = 8


@njit(cache=True, _nrt=False)
def _evaluate_range(geo, law, st, c, hot, feats, dt, travel, skip, flags, pairs, work, start, stop):
    """The groups of pair blocks start:stop.  Two passes: a lean loop lists the groups not
    proven apart in work (from the block's first group on), then only these go through
    the (large, inlined) evaluation; one loop with the test inside the evaluation cost
    4-5 times more per skipped group.  A block whose smallest gap_ref proves the pair
    apart is passed over whole; the blocks evaluated get their summaries anew.

    The hot groups of a block (pairs.hot_start[p]:hot_start[p + 1], in the dense copy
    hot; Simulation, "hot groups") stand in c with gap_ref +inf and kind 0, so that the
    listing of c passes them over and the summaries count them once, from hot; they are
    listed after the others, in the same work range (their slot s as -1 - s).  A block
    with hot groups keeps the smallest gap_ref of its other groups (pairs.cold_gap):
    while that proves them apart, only its hot groups are listed (a touching pair's
    block is otherwise listed whole at every step)."""
    first = pairs.start[start]
    m = first
    for p in range(start, stop):
        # the pair's odometer: this step's relative displacement bound added (every block,
        # every step, skipped or not)
        pairs.travel[p] += _relative_step_bound(geo, st, travel, pairs.body_i[p], pairs.body_j[p], dt)
        if skip:
            limit = _apart_limit(pairs, p)
            if pairs.gap_ref[p] > limit or pairs.cold_gap[p] > limit:
                # the whole block, or all of its groups but the hot ones, proven apart
                continue
            for g in range(pairs.start[p], pairs.start[p + 1]):
                if not c.gap_ref[g] > limit:
                    work[m] = g
                    m += 1
        else:
            for g in range(pairs.start[p], pairs.start[p + 1]):
                if not c.gap_ref[g] == math.inf:        # (a hot group's stand-in)
                    work[m] = g
                    m += 1
    cold_end = m
    for p in range(start, stop):
        if skip:
            limit = _apart_limit(pairs, p)
            if pairs.gap_ref[p] > limit:
                continue
            for s in range(pairs.hot_start[p], pairs.hot_start[p + 1]):
                if not hot.gap_ref[s] > limit:
                    work[m] = -1 - s
                    m += 1
        else:
            for s in range(pairs.hot_start[p], pairs.hot_start[p + 1]):
                work[m] = -1 - s
                m += 1
    p = start
    for q in range(first, cold_end):
        g = work[q]
        while g >= pairs.start[p + 1]:      # the block of g (work is in increasing order)
            p += 1
        _evaluate_group(geo, law, st, c, feats, dt, travel, skip, flags, g, pairs.travel[p])
    p = start
    for q in range(cold_end, m):
        s = -1 - work[q]
        while s >= pairs.hot_start[p + 1]:
            p += 1
        _evaluate_group(geo, law, st, hot, feats, dt, travel, skip, flags, s, pairs.travel[p])
    for p in range(start, stop):
        # (the odometers are not changed by the evaluation: the same tests as above)
        if skip and pairs.gap_ref[p] > _apart_limit(pairs, p):
            continue
        low = math.inf
        touching = 0
        if skip and pairs.cold_gap[p] > _apart_limit(pairs, p):
            low = pairs.cold_gap[p]         # not evaluated: none touching, the same bounds
        else:
            for g in range(pairs.start[p], pairs.start[p + 1]):
                low = min(low, c.gap_ref[g])
                if c.kind[g] != KIND_NONE:
                    touching += 1
            if pairs.hot_start[p + 1] > pairs.hot_start[p]:
                pairs.cold_gap[p] = low
        for s in range(pairs.hot_start[p], pairs.hot_start[p + 1]):
            low = min(low, hot.gap_ref[s])
            if hot.kind[s] != KIND_NONE:
                touching += 1
        pairs.gap_ref[p] = low
        pairs.touching[p] = touching


@njit(cache=True, parallel=True, _nrt=False)
def evaluate_contacts(geo, law, st, c, hot, feats, dt, travel, skip, flags, pairs, work, parallel):
    """Contact geometry and forces of every group (Eqs. 1-4), history updated in place.

    travel[b, 1]: free body b's displacement bound of the step just drifted (any of its
    core points moved at most that far; kick_and_check and displacement_since_rebuild
    set it for the next drift); travel[b, 0], its odometer since the rebuild, is not
    used here.  skip: leave out the groups proven apart (see _apart_limit), and the pair
    blocks all of whose groups are; False evaluates every group, with the same result.
    pairs: the groups' pair blocks (model.Pairs; their odometers and summaries are
    updated: call it once per drift); hot: the dense copy of the groups pairs.hot_index
    (Simulation, "hot groups"; empty with pairs.hot_start all zero: none); work: scratch
    of one entry per group of c.
    flags[i] = FLAG_LOST for the free body i of a group whose deep contact could not be
    followed (vertex_group_contact); other entries are left as they are."""
    n = pairs.body_i.shape[0]
    if parallel:
        for k in prange((n + PAIR_CHUNK - 1) // PAIR_CHUNK):
            _evaluate_range(geo, law, st, c, hot, feats, dt, travel, skip, flags, pairs, work, k * PAIR_CHUNK,
                            min(n, (k + 1) * PAIR_CHUNK))
    else:
        _evaluate_range(geo, law, st, c, hot, feats, dt, travel, skip, flags, pairs, work, 0, n)


@njit(cache=True, _nrt=False, inline='always')
def _handover_limit(bound):
    """The overlap beyond which a contact that starts (or opens) in this step must have
    been there before (or be there still) but for the group that carries it: a take-over
    (a hand-back); bound: _relative_step_bound of the pair, padded for the rounding."""
    return bound * (1.0 + HANDOVER_REL_PAD) + HANDOVER_ABS_PAD


@njit(cache=True, _nrt=False, inline='always')
def _relative_step_bound(geo, st, travel, i, j, dt):
    """A bound on how much the distance between any core point of body i and any core
    point of body j (a free body or a support) changed in the step just drifted:
    |dt (v_i - v_j)| (the drift moved each body by dt times its half-step velocity,
    st.vel now) plus, for each body, its step bound travel[b, 1] less its translation
    |dt v_b|: the sweep of its core by the rotation and the rounding pad
    (_displacement_and_step).  So a group apart at the last step overlaps by at most this
    now, one that separated overlapped by at most this at the last step, and any feature
    distance of the pair changed by at most this (a common translation of the two
    bodies changes none)."""
    vi = st.vel[i]
    ti = dt * math.sqrt(vi[0] * vi[0] + vi[1] * vi[1] + vi[2] * vi[2])
    rest = max(0.0, travel[i, 1] - ti)
    if j < geo.nfree:
        vj = st.vel[j]
        tj = dt * math.sqrt(vj[0] * vj[0] + vj[1] * vj[1] + vj[2] * vj[2])
        rest += max(0.0, travel[j, 1] - tj)
        dx, dy, dz = vi[0] - vj[0], vi[1] - vj[1], vi[2] - vj[2]
        return dt * math.sqrt(dx * dx + dy * dy + dz * dz) + rest
    return ti + rest


@njit(cache=True, _nrt=False, inline='always')
def _apart_limit(pairs, p):
    """The gap_ref above which a group of pair block p is proven apart, so that its
    evaluation can be left out.

    P(t) = pairs.travel[p], the pair's odometer (the sum, over the steps since the
    rebuild, of _relative_step_bound), bounds how much any feature distance of the pair
    has changed, so between two evaluations at s and t by at most P(t) - P(s): the
    relative motion of the two bodies, not their paths (a mass sliding as a block proves
    its pairs apart for as long as it does not deform).  When the group was apart at s
    with gap(s), a relative travel below which it stays apart (a lower bound on its
    feature distance minus the radii, or for edges the travel before their closest
    points can become interior), gap_ref = gap(s) + P(s), and P(t) - P(s) < gap(s), i.e.
    gap_ref > P(t), proves it still apart at t: it has no history (kind 0, fn 0), its
    evaluation would write nothing, so it is left out.  gap_ref is -inf for touching
    groups, after a restore and when no useful bound is known; a rebuild carries the
    margin left, gap_ref - P, over to the groups it keeps where it still holds
    (neighbors.transfer_history).  The limit is P(t) with a relative and an absolute
    margin for the rounding of the sums."""
    return odometer_limit(pairs.travel[p])


@njit(cache=True, _nrt=False, inline='always')
def _evaluate_group(geo, law, st, c, feats, dt, travel, skip, flags, g, pair_travel):
    # the pair's relative displacement bound of the step: a gap bound is worth computing
    # only when it exceeds it (else it would not skip even the next step), and it tells
    # hand-overs from approaches and separations
    bound = _relative_step_bound(geo, st, travel, c.body_i[g], c.body_j[g], dt)
    step_sum = bound if skip else math.inf
    if c.side[g] == SIDE_EDGE_EDGE:
        kind, h, px, py, pz, nx, ny, nz, gap, lost = edge_group_contact(c, g, geo, st.world_vertices,
                                                                        step_sum)
    else:
        kind, h, px, py, pz, nx, ny, nz, gap, lost = vertex_group_contact(c, feats, g, geo, st.world_vertices,
                                                                          st.world_normals, st.pos, st.rot,
                                                                          step_sum)
    if lost:
        flags[c.body_i[g]] = FLAG_LOST      # the same value from any thread
    if kind == KIND_NONE:
        if c.kind[g] != KIND_NONE or c.fn[g] != 0.0:
            hand_back = c.kind[g] != KIND_NONE and dt > 0.0 and c.overlap[g] > _handover_limit(bound)
            _open_group(c, g, law, geo, hand_back)
        if skip:
            c.gap_ref[g] = gap + pair_travel
        return
    if skip:
        c.gap_ref[g] = -math.inf
    i = c.body_i[g]
    j = c.body_j[g]
    mi = geo.material[i]
    mj = geo.material[j]
    kn = law.kn[mi, mj]
    en2 = law.en2[mi, mj]
    kt = law.kt[mi, mj]
    mu = law.mu[mi, mj]
    was_open = c.kind[g] == KIND_NONE
    if was_open and dt > 0.0 and h > _handover_limit(bound):
        # a take-over (docs/physics.md): no approach within the step can have made this
        # overlap (had the group been apart at the last step, h would be at most the
        # bound), so it was already there, carried by another group of the pair or by
        # none (a corner entering a face, an edge crossing entering its edges'
        # interiors); the contact starts on the unloading line, like the contacts it
        # continues, and its elastic energy, which no work paid for, is booked as added
        fn = en2 * kn * h
        c.added_handover[g] += normal_elastic_energy(h, kn, en2)
    else:
        fn_old = 0.0 if was_open else c.fn[g]
        h_old = 0.0 if was_open else c.overlap[g]
        fn = normal_force(fn_old, h_old, h, kn, en2)
        c.diss_normal[g] += (0.5 * (fn_old + fn) * (h - h_old)
                             - (normal_elastic_energy(h, kn, en2) - normal_elastic_energy(h_old, kn, en2)))
    fx = fy = fz = 0.0
    if kt > 0.0 and mu > 0.0:
        tx, ty, tz = c.ft[g, 0], c.ft[g, 1], c.ft[g, 2]
        old_mag2 = tx * tx + ty * ty + tz * tz
        if old_mag2 > 0.0:
            # stored force turned into the new tangent plane, magnitude kept
            tn = tx * nx + ty * ny + tz * nz
            tx -= tn * nx
            ty -= tn * ny
            tz -= tn * nz
            new_mag2 = tx * tx + ty * ty + tz * tz
            if new_mag2 > 0.0:
                scale = math.sqrt(old_mag2 / new_mag2)
                tx *= scale
                ty *= scale
                tz *= scale
        rix, riy, riz = px - st.pos[i, 0], py - st.pos[i, 1], pz - st.pos[i, 2]
        rjx, rjy, rjz = px - st.pos[j, 0], py - st.pos[j, 1], pz - st.pos[j, 2]
        wi = st.angvel_half[i]
        wj = st.angvel_half[j]
        vx = (st.vel[i, 0] + wi[1] * riz - wi[2] * riy) - (st.vel[j, 0] + wj[1] * rjz - wj[2] * rjy)
        vy = (st.vel[i, 1] + wi[2] * rix - wi[0] * riz) - (st.vel[j, 1] + wj[2] * rjx - wj[0] * rjz)
        vz = (st.vel[i, 2] + wi[0] * riy - wi[1] * rix) - (st.vel[j, 2] + wj[0] * rjy - wj[1] * rjx)
        vn = vx * nx + vy * ny + vz * nz
        dx = (vx - vn * nx) * dt
        dy = (vy - vn * ny) * dt
        dz = (vz - vn * nz) * dt
        fx = tx - kt * dx
        fy = ty - kt * dy
        fz = tz - kt * dz
        mag2 = fx * fx + fy * fy + fz * fz
        cap = mu * fn
        if mag2 > cap * cap:
            s = cap / math.sqrt(mag2)
            fx *= s
            fy *= s
            fz *= s
        work_on_contact = -0.5 * ((tx + fx) * dx + (ty + fy) * dy + (tz + fz) * dz)
        c.diss_friction[g] += work_on_contact - ((fx * fx + fy * fy + fz * fz) - old_mag2) / (2.0 * kt)
    c.kind[g] = kind
    c.fn[g] = fn
    c.overlap[g] = h
    c.ft[g, 0] = fx
    c.ft[g, 1] = fy
    c.ft[g, 2] = fz
    c.point[g, 0] = px
    c.point[g, 1] = py
    c.point[g, 2] = pz
    c.normal[g, 0] = nx
    c.normal[g, 1] = ny
    c.normal[g, 2] = nz
    c.force[g, 0] = fn * nx + fx
    c.force[g, 1] = fn * ny + fy
    c.force[g, 2] = fn * nz + fz


@njit(cache=True, _nrt=False)
def _accumulate_range(geo, st, c, hot, pairs, start, stop):
    for b in range(start, stop):
        _accumulate_body(geo, st, c, hot, pairs, b)


@njit(cache=True, parallel=True, _nrt=False)
def accumulate_forces(geo, st, c, hot, pairs, parallel):
    """Force and torque on every free body, summed over its groups in increasing order
    (its pair blocks in increasing order, the groups of each in order, a hot group at its
    own index), passing over the blocks with no touching group."""
    n = geo.nfree
    if parallel:
        for k in prange(n_chunks(n)):
            _accumulate_range(geo, st, c, hot, pairs, k * CHUNK, min(n, (k + 1) * CHUNK))
    else:
        _accumulate_range(geo, st, c, hot, pairs, 0, n)


@njit(cache=True, _nrt=False, inline='always')
def _accumulate_body(geo, st, c, hot, pairs, b):
    fx = fy = fz = 0.0
    mx = my = mz = 0.0
    for k in range(pairs.body_start[b], pairs.body_start[b + 1]):
        p = pairs.body_pairs[k]
        if pairs.touching[p] == 0:
            continue
        sgn = 1.0 if pairs.body_i[p] == b else -1.0
        s = pairs.hot_start[p]
        s_end = pairs.hot_start[p + 1]
        for g in range(pairs.start[p], pairs.start[p + 1]):
            if s < s_end and pairs.hot_index[s] == g:
                # a hot group: its values are in the dense copy (c holds a stand-in)
                src = hot
                r = s
                s += 1
            else:
                src = c
                r = g
            if src.kind[r] == KIND_NONE:
                continue
            Fx = sgn * src.force[r, 0]
            Fy = sgn * src.force[r, 1]
            Fz = sgn * src.force[r, 2]
            rx = src.point[r, 0] - st.pos[b, 0]
            ry = src.point[r, 1] - st.pos[b, 1]
            rz = src.point[r, 2] - st.pos[b, 2]
            fx += Fx
            fy += Fy
            fz += Fz
            mx += ry * Fz - rz * Fy
            my += rz * Fx - rx * Fz
            mz += rx * Fy - ry * Fx
    st.force[b, 0] = fx
    st.force[b, 1] = fy
    st.force[b, 2] = fz
    st.torque[b, 0] = mx
    st.torque[b, 1] = my
    st.torque[b, 2] = mz


@njit(cache=True, _nrt=False)
def _kick_range(geo, st, gravity, dt, half, flags, start, stop):
    for b in range(start, stop):
        _kick_body(geo, st, gravity, dt, half, flags, b)


@njit(cache=True, parallel=True, _nrt=False)
def kick(geo, st, gravity, dt, half, flags, parallel):
    """Step 5 (half=True), or the start-up evaluation (half=False); flags[b] = FLAG_NONFINITE if
    not finite (a flag set before is kept: flags only ever stop a run)."""
    n = geo.nfree
    if parallel:
        for k in prange(n_chunks(n)):
            _kick_range(geo, st, gravity, dt, half, flags, k * CHUNK, min(n, (k + 1) * CHUNK))
    else:
        _kick_range(geo, st, gravity, dt, half, flags, 0, n)


@njit(cache=True, _nrt=False, inline='always')
def _kick_body(geo, st, gravity, dt, half, flags, b):
    im = geo.inv_mass[b]
    for k in range(3):
        st.acc[b, k] = st.force[b, k] * im + gravity[k]
        if half:
            st.vel[b, k] += 0.5 * dt * st.acc[b, k]
            st.angmom[b, k] += 0.5 * dt * st.torque[b, k]
    wx, wy, wz = angular_velocity_from_momentum(geo, st, b, st.angmom[b, 0], st.angmom[b, 1],
                                                st.angmom[b, 2])
    st.angvel[b, 0] = wx
    st.angvel[b, 1] = wy
    st.angvel[b, 2] = wz
    euler_angular_acceleration(geo, st, b)
    ok = True
    for k in range(3):
        ok = ok and math.isfinite(st.pos[b, k]) and math.isfinite(st.vel[b, k]) \
            and math.isfinite(st.angvel[b, k])
    if not ok:
        flags[b] = FLAG_NONFINITE


@njit(cache=True, _nrt=False)
def _displacement_range(geo, st, ref_pos, ref_quat, dt, out, travel, start, stop):
    for b in range(start, stop):
        out[b], travel[b, 1] = _displacement_and_step(geo, st, ref_pos, ref_quat, dt, b)


@njit(cache=True, parallel=True, _nrt=False)
def displacement_since_rebuild(geo, st, ref_pos, ref_quat, dt, out, travel, parallel):
    """Bound, for every free body, on how far any of its points will be from where it
    was at the last rebuild after the next drift: translation plus the sweep of the
    core by the rotation (2 R sin(theta / 2)); and travel[:, 1], the bound of the next
    drift alone (the same values kick_and_check gives the same state)."""
    n = geo.nfree
    if parallel:
        for k in prange(n_chunks(n)):
            _displacement_range(geo, st, ref_pos, ref_quat, dt, out, travel, k * CHUNK,
                                min(n, (k + 1) * CHUNK))
    else:
        _displacement_range(geo, st, ref_pos, ref_quat, dt, out, travel, 0, n)


@njit(cache=True, _nrt=False)
def _kick_check_range(geo, st, gravity, dt, flags, ref_pos, ref_quat, moved, travel, start, stop):
    for b in range(start, stop):
        _kick_body(geo, st, gravity, dt, True, flags, b)
        moved[b], step = _displacement_and_step(geo, st, ref_pos, ref_quat, dt, b)
        travel[b, 0] += step
        travel[b, 1] = step


@njit(cache=True, parallel=True, _nrt=False)
def kick_and_check(geo, st, gravity, dt, flags, ref_pos, ref_quat, moved, travel, parallel):
    """kick (step 5), displacement_since_rebuild and the odometers (travel, see
    evaluate_contacts: the next step's displacement bound added) in one pass over the
    bodies (one parallel region less per step)."""
    n = geo.nfree
    if parallel:
        for k in prange(n_chunks(n)):
            _kick_check_range(geo, st, gravity, dt, flags, ref_pos, ref_quat, moved, travel, k * CHUNK,
                              min(n, (k + 1) * CHUNK))
    else:
        _kick_check_range(geo, st, gravity, dt, flags, ref_pos, ref_quat, moved, travel, 0, n)


#: absolute pad of a step's displacement bound (m): the rounding of the position update and
#: of the world vertices, for positions within a few km of the origin
STEP_PAD = 1.0e-15


@njit(cache=True, _nrt=False, inline='always')
def _displacement_and_step(geo, st, ref_pos, ref_quat, dt, b):
    """Bounds on how far any core point of free body b will be after the next drift
    (a) from where it was at the last rebuild and (b) from where it is now: translation
    plus the sweep of the core by the rotation, 2 R sin(theta / 2).  sin(theta / 2) of
    the step is the norm of the vector part of q_next q*, accurate for the tiny angles
    of one step (1 - cos would lose them)."""
    d2 = 0.0
    s2 = 0.0
    big = 1.0
    for k in range(3):
        step = dt * (st.vel[b, k] + 0.5 * dt * st.acc[b, k])
        nxt = st.pos[b, k] + step
        d2 += (nxt - ref_pos[b, k]) ** 2
        s2 += step * step
        big = max(big, abs(nxt))
    q0, q1, q2, q3 = advanced_quat(st.quat[b], st.angvel[b], st.angacc[b], dt)
    dot = abs(q0 * ref_quat[b, 0] + q1 * ref_quat[b, 1] + q2 * ref_quat[b, 2] + q3 * ref_quat[b, 3])
    sin_half = math.sqrt(max(0.0, 1.0 - min(1.0, dot) ** 2))
    p0, p1, p2, p3 = st.quat[b, 0], st.quat[b, 1], st.quat[b, 2], st.quat[b, 3]
    v1 = p0 * q1 - q0 * p1 - (q2 * p3 - q3 * p2)
    v2 = p0 * q2 - q0 * p2 - (q3 * p1 - q1 * p3)
    v3 = p0 * q3 - q0 * p3 - (q1 * p2 - q2 * p1)
    step_sin_half = math.sqrt(v1 * v1 + v2 * v2 + v3 * v3)
    reach = 2.0 * geo.core_radius[b]
    return (math.sqrt(d2) + reach * sin_half,
            math.sqrt(s2) + reach * step_sin_half + STEP_PAD * (big + geo.core_radius[b]))


@njit(cache=True, _nrt=False)
def advance(geo, law, st, c, hot, feats, pairs, ref_pos, ref_quat, gravity, dt, skin,
            n_steps, counts, flags, moved, travel, skip, work, active, parallel):
    """Run up to n_steps steps; counts[0] is the step counter.

    parallel: run the kernels on all threads (useful_gap it from a few dozen bodies;
    parallel=False runs the same kernels on the calling thread, with
    bit-identical results).

    Returns (status, steps_done): STATUS_REBUILD after a step when the next
    drift would take some body more than skin / 2 from where it was at the last
    rebuild (the caller rebuilds the lists and calls again); STATUS_NONFINITE
    when a value is not finite; STATUS_LOST_CONTACT when a deep contact could not be
    followed (flags say which bodies).

    moved must hold displacement_since_rebuild for the state given (kick_and_check keeps it
    up to date from step to step, and the odometers travel); skip: see evaluate_contacts.  Free bodies with
    active[b] = 0 (they left the domain, touch nothing) trigger no rebuild."""
    nfree = geo.nfree
    limit = 0.5 * skin
    for s in range(n_steps):
        drift(geo, st, dt, parallel)
        evaluate_contacts(geo, law, st, c, hot, feats, dt, travel, skip, flags, pairs, work, parallel)
        accumulate_forces(geo, st, c, hot, pairs, parallel)
        kick_and_check(geo, st, gravity, dt, flags, ref_pos, ref_quat, moved, travel, parallel)
        counts[0] += 1
        for b in range(nfree):
            if flags[b] != 0:
                return STATUS_NONFINITE if flags[b] == FLAG_NONFINITE else STATUS_LOST_CONTACT, s + 1
        for b in range(nfree):
            if moved[b] > limit and active[b] != 0:
                return STATUS_REBUILD, s + 1
    return STATUS_OK, n_steps


@njit(cache=True, _nrt=False)
def initial_forces(geo, law, st, c, hot, feats, pairs, gravity, flags, travel, work, parallel):
    """Contacts, forces and accelerations at t = 0 (contacts start with no history; every
    group evaluated)."""
    evaluate_contacts(geo, law, st, c, hot, feats, 0.0, travel, False, flags, pairs, work, parallel)
    accumulate_forces(geo, st, c, hot, pairs, parallel)
    kick(geo, st, gravity, 0.0, False, flags, parallel)
