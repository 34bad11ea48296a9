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

Step 4 is the narrow phase of each contact group (detection.vertex_group_contact,
detection.edge_group_contact) handed to the contact law (contact_law.py); this module
owns the integrator, the step and its bookkeeping (which groups a step may leave out,
the hand-overs), nothing of the law.

Parallel and deterministic: bodies and contact groups are processed in fixed chunks,
each writing only its own slots; the forces on a body are summed over its contact
groups in a fixed order (its pair blocks in increasing order, model.Pairs), so results
do not depend on the number of threads, nor on the variant that runs them.

Variants (compiled only when a scene uses them; docs/physics.md, "Where the model
lives"): `step_kernels(parallel, edges)` gives the step loop and the start-up evaluation
of a scene: parallel (the chunks in numba.prange; serial scenes, below
PARALLEL_MIN_BODIES free bodies, compile no parallel code) and edges (the scene can have
edge-edge groups; spheres on plates compile no edge kernel).  Every variant runs the
same chunk functions: the same bits.
"""
import math

import numpy as np
from numba import njit, prange

from .contact_law import (applied_tangential_force, normal_dissipation, normal_elastic_energy, normal_step,
                          opening_energy, takeover_force, tangential_force)
from .detection import KIND_NONE, SIDE_EDGE_EDGE, edge_group_contact, vertex_group_contact
from .geometry import quat_multiply, quat_to_matrix_into
from .history import odometer_limit

STATUS_OK = 0
STATUS_REBUILD = 1
STATUS_NONFINITE = 2
STATUS_LOST_CONTACT = 3     # a deep contact could not be followed (vertex_group_contact)

# per-body flags (nonzero stops the run)
FLAG_NONFINITE = 1
FLAG_LOST = 2

#: a new contact is a take-over (an opening a hand-back) when its overlap (its previous one)
#: exceeds the bound on the step's relative displacement by this relative and absolute pad
#: (m): the rounding of the positions
HANDOVER_REL_PAD = 1.0e-9
HANDOVER_ABS_PAD = 1.0e-12

# How the kernels are laid out (numba 0.60-0.68 pitfalls and compile time):
# * inside prange loops, writes through a namedtuple's array attribute
#   (st.vel[b] = ...) are lost, also when the writing function is inlined into
#   the loop body;
# * a call that passes the namedtuples to a function that is not inlined costs
#   hundreds of register/stack moves (every array is several words): the per-item
#   functions (a body, a contact group) are inlined (inline="always") into a chunk
#   function;
# * Numba's inlining costs compile time that grows faster than the code inlined: each
#   large inlined function has a single call site (the contact group's evaluation is
#   one call in _evaluate_chunk, for the groups of c and of the hot copy alike);
# * a record of records (records.ContactSet) as an argument of a call inside a prange
#   loop breaks Numba's parallel lowering ("scalar type Contacts given for non scalar
#   argument"): the kernels unpack it before their loops and the chunk functions take
#   its flat records;
# * a prange loop's index is int64 while Numba types the loop and uint64 in the threads'
#   function it makes of it: each chunk function would be compiled twice; the parallel
#   drivers pass np.int64(k), the type of the serial loops' index too;
# * a constant argument in a call from compiled code (0, False) makes Numba compile the
#   callee again for that literal value: the chunk functions take the chunk's index k,
#   a loop variable, never a constant.
# So each kernel splits its items into fixed chunks (CHUNK bodies, PAIR_CHUNK pair
# blocks); a loop over the chunk indices (prange in the parallel variants, range in the
# serial ones) calls one chunk function per chunk.  Items are independent, so the
# chunking does not change any result.  The kernels allocate nothing and run without
# reference counting (_nrt=False).

CHUNK = 64
#: pair blocks per chunk of the contact evaluation (about 25 groups each in a brick pile)
PAIR_CHUNK = 8
#: absolute pad of a step's displacement bound (m): the rounding of the position update and
#: of the world vertices, for positions within a few km of the origin
STEP_PAD = 1.0e-15


@njit(cache=True, _nrt=False, inline='always')
def n_chunks(n):
    return (n + CHUNK - 1) // CHUNK


@njit(cache=True, _nrt=False, inline='always')
def n_pair_chunks(n):
    return (n + PAIR_CHUNK - 1) // PAIR_CHUNK


# ---------------------------------------------------------------- bodies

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
def update_world_geometry(geo, st, first, last):
    """Rotation matrices, world vertices and face normals of bodies first..last-1 (at
    start-up and after a restore: serial)."""
    for b in range(first, last):
        _body_geometry(geo, st, b)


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


@njit(cache=True, _nrt=False)
def _drift_chunk(geo, st, dt, k):
    """Steps 1-3 for the free bodies of chunk k, then their world geometry and the mean
    angular velocity of the step."""
    for b in range(k * CHUNK, min(geo.nfree, (k + 1) * CHUNK)):
        _drift_body(geo, st, b, dt)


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
def _kick_chunk(geo, st, step, half, flags, k):
    """Step 5 (half=True), or the start-up evaluation (half=False), for the free bodies of
    chunk k; flags[b] = FLAG_NONFINITE if not finite (a flag set before is kept: flags
    only ever stop a run)."""
    for b in range(k * CHUNK, min(geo.nfree, (k + 1) * CHUNK)):
        _kick_body(geo, st, step.gravity, step.dt, half, flags, b)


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
def displacement_since_rebuild(geo, st, verlet, dt):
    """For every free body, verlet.moved: a bound on how far any of its points will be
    from where it was at the last rebuild after the next drift (translation plus the
    sweep of the core by the rotation, 2 R sin(theta / 2)); and verlet.travel[:, 1], the
    bound of the next drift alone (the values _kick_check_chunk gives the same state).
    After a rebuild or a restore: serial."""
    for b in range(geo.nfree):
        verlet.moved[b], verlet.travel[b, 1] = _displacement_and_step(geo, st, verlet.ref_pos, verlet.ref_quat,
                                                                      dt, b)


@njit(cache=True, _nrt=False)
def _kick_check_chunk(geo, st, step, verlet, flags, k):
    """Step 5, the displacement bounds (displacement_since_rebuild) and the odometers of
    the free bodies of chunk k in one pass (one parallel region less per step)."""
    for b in range(k * CHUNK, min(geo.nfree, (k + 1) * CHUNK)):
        _kick_body(geo, st, step.gravity, step.dt, True, flags, b)
        verlet.moved[b], bound = _displacement_and_step(geo, st, verlet.ref_pos, verlet.ref_quat, step.dt, b)
        verlet.travel[b, 0] += bound
        verlet.travel[b, 1] = bound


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
def _accumulate_chunk(geo, st, c, hot, pairs, k):
    """Force and torque on the free bodies of chunk k, summed over each one's groups in
    increasing order (its pair blocks in increasing order, the groups of each in order, a
    hot group at its own index), passing over the blocks with no touching group."""
    for b in range(k * CHUNK, min(geo.nfree, (k + 1) * CHUNK)):
        _accumulate_body(geo, st, c, hot, pairs, b)


# ---------------------------------------------------------------- contact groups

@njit(cache=True, _nrt=False, inline='always')
def _open_group(c, g, law, geo, hand_back):
    """The group's contact opened: its remaining elastic energy (contact_law.opening_energy)
    counts as dissipated, the normal part as removed by the model (added_handover falls)
    for a hand-back (an opening at an overlap the step's motion cannot have undone,
    docs/physics.md)."""
    if c.kind[g] != KIND_NONE:
        mi = geo.material[c.body_i[g]]
        mj = geo.material[c.body_j[g]] if c.material[g] < 0 else c.material[g]
        normal, tangential = opening_energy(c.overlap[g], c.ft[g, 0], c.ft[g, 1], c.ft[g, 2], law.kn[mi, mj],
                                            law.en2[mi, mj], law.kt[mi, mj])
        if hand_back:
            c.added_handover[g] -= normal
        else:
            c.diss_normal[g] += normal
        if law.kt[mi, mj] > 0.0:
            c.diss_friction[g] += tangential
    c.kind[g] = KIND_NONE
    c.fn[g] = 0.0
    c.fn_applied[g] = 0.0
    c.overlap[g] = 0.0
    c.overlap_prev[g] = 0.0
    for k in range(3):
        c.ft[g, k] = 0.0
        c.force[g, k] = 0.0


@njit(cache=True, _nrt=False, inline='always')
def _apply_contact(geo, law, st, c, g, step, flags, bound, pair_travel, hit):
    """Group g's narrow-phase result `hit` (kind, overlap h, point p, normal n, gap, lost,
    material: detection.vertex_group_contact) through the contact law: the group's force, history
    and energies updated in place.

    bound: the pair's relative displacement bound of the step (_relative_step_bound):
    it tells hand-overs from approaches and separations; pair_travel: the pair's odometer
    (the gap bound of an apart group is stored against it, _apart_limit)."""
    kind, h, px, py, pz, nx, ny, nz, gap, lost, material = hit
    dt = step.dt
    skip = step.skip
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
    mj = geo.material[j] if material < 0 else material       # a terrain surface: the triangle's
    kn = law.kn[mi, mj]
    en2 = law.en2[mi, mj]
    # the relative velocity of the contact point (i's material point less j's), with the
    # mean velocities of the step
    rix, riy, riz = px - st.pos[i, 0], py - st.pos[i, 1], pz - st.pos[i, 2]
    rjx, rjy, rjz = px - st.pos[j, 0], py - st.pos[j, 1], pz - st.pos[j, 2]
    wi = st.angvel_half[i]
    wj = st.angvel_half[j]
    vx = (st.vel[i, 0] + wi[1] * riz - wi[2] * riy) - (st.vel[j, 0] + wj[1] * rjz - wj[2] * rjy)
    vy = (st.vel[i, 1] + wi[2] * rix - wi[0] * riz) - (st.vel[j, 1] + wj[2] * rjx - wj[0] * rjz)
    vz = (st.vel[i, 2] + wi[0] * riy - wi[1] * rix) - (st.vel[j, 2] + wj[0] * rjy - wj[1] * rjx)
    was_open = c.kind[g] == KIND_NONE
    if was_open and dt > 0.0 and h > _handover_limit(bound):
        # a take-over (docs/physics.md): no approach within the step can have made this
        # overlap (had the group been apart at the last step, h would be at most the
        # bound), so it was already there, carried by another group of the pair or by
        # none (a corner entering a face, an edge crossing entering its edges'
        # interiors); the contact starts on the unloading line, like the contacts it
        # continues (or, handover "loading", from zero force), and its elastic energy,
        # which no work paid for, is booked as added
        fn = takeover_force(h, kn, en2, law.handover_loading)
        applied = fn
        h_kept = h
        c.added_handover[g] += normal_elastic_energy(h, kn, en2)
    else:
        approach = -dt * (vx * nx + vy * ny + vz * nz)
        min_response = dt * dt * (geo.inv_mass[i] + geo.inv_mass[j])
        # the part of the overlap's second difference the normal force did not make
        external_share = 0.0
        if not was_open and h < c.overlap[g]:
            if j >= geo.nfree:
                external_share = -dt * dt * (nx * step.gravity[0] + ny * step.gravity[1] + nz * step.gravity[2])
            if c.overlap[g] >= c.overlap_prev[g]:
                external_share += _tangential_share(geo, st, c, g, i, j, dt)
        fn, applied, h_kept = normal_step(c.fn[g], c.fn_applied[g], c.overlap_prev[g], c.overlap[g], h, kn, en2,
                                          approach, was_open, min_response, external_share)
        if was_open:
            c.diss_normal[g] += normal_dissipation(0.0, 0.0, applied, h, kn, en2)
        else:
            c.diss_normal[g] += normal_dissipation(c.fn_applied[g], c.overlap[g], applied, h, kn, en2)
    # the pair's mean spin about the normal over the step turns the stored force with it
    spin = 0.5 * dt * ((wi[0] + wj[0]) * nx + (wi[1] + wj[1]) * ny + (wi[2] + wj[2]) * nz)
    # the time in contact within the step: a contact that started within it (h_kept < 0,
    # the overlap one step earlier) has slid only for the part of the step after the touch
    in_contact = dt
    first = was_open and h_kept < 0.0
    if first:
        in_contact = dt * h / (h - h_kept)
    fx, fy, fz, friction = tangential_force(c.ft[g, 0], c.ft[g, 1], c.ft[g, 2], nx, ny, nz, vx, vy, vz,
                                            in_contact, law.kt[mi, mj], law.mu[mi, mj], fn, spin)
    vn = vx * nx + vy * ny + vz * nz
    ax, ay, az, extra = applied_tangential_force(fx, fy, fz, fn, applied, law.mu[mi, mj], (vx - vn * nx) * in_contact,
                                                 (vy - vn * ny) * in_contact, (vz - vn * nz) * in_contact, first)
    c.diss_friction[g] += friction + extra
    c.kind[g] = kind
    c.material[g] = material
    c.fn[g] = fn
    c.fn_applied[g] = applied
    c.overlap_prev[g] = h_kept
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
    c.force[g, 0] = applied * nx + ax
    c.force[g, 1] = applied * ny + ay
    c.force[g, 2] = applied * nz + az


@njit(cache=True, _nrt=False)
def _tangential_share(geo, st, c, g, i, j, dt):
    """-dt^2 n . (M_i + M_j) f_t: the second difference of group g's overlap that its
    tangential force of the last step made, through the bodies' masses and rotation (M_b
    the mobility of body b at the contact point, f/m_b + (I_b^-1 (r_b x f)) x r_b; f_t
    the force applied less its normal part, at the last step's point and normal)."""
    nx, ny, nz = c.normal[g, 0], c.normal[g, 1], c.normal[g, 2]
    an = c.fn_applied[g]
    tx, ty, tz = c.force[g, 0] - an * nx, c.force[g, 1] - an * ny, c.force[g, 2] - an * nz
    share = 0.0
    for b in (i, j):
        rx, ry, rz = c.point[g, 0] - st.pos[b, 0], c.point[g, 1] - st.pos[b, 1], c.point[g, 2] - st.pos[b, 2]
        # (I^-1 (r x f)) . (r x n): the rotation's part of n . M f (the translation's, n . f / m, is 0)
        wx, wy, wz = angular_velocity_from_momentum(geo, st, b, ry * tz - rz * ty, rz * tx - rx * tz,
                                                    rx * ty - ry * tx)
        share += wx * (ry * nz - rz * ny) + wy * (rz * nx - rx * nz) + wz * (rx * ny - ry * nx)
    return -dt * dt * share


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
    (history.transfer_history).  The limit is P(t) with a relative and an absolute
    margin for the rounding of the sums."""
    return odometer_limit(pairs.travel[p])



def _make_evaluate_chunk(edges):
    """The contact evaluation of a chunk of pair blocks, for scenes with edge-edge groups
    (edges) or without (the edge narrow phase is then not compiled)."""

    @njit(cache=True, _nrt=False)
    def evaluate_chunk(geo, law, st, c, hot, feats, pairs, step, verlet, scratch, k):
        """The groups of the pair blocks of chunk k (PAIR_CHUNK blocks).  Two passes: a lean
        loop lists the groups not proven apart in work (from the chunk's first group on),
        then only these go through the (large, inlined) evaluation; one loop with the test
        inside the evaluation cost 4-5 times more per skipped group.  A block whose
        smallest gap_ref proves the pair apart is passed over whole; the blocks evaluated
        get their summaries anew.

        The hot groups of a block (pairs.hot_start[p]:hot_start[p + 1], in the dense copy
        hot; Simulation, "hot groups") stand in c with gap_ref +inf and kind 0, so that
        the listing of c passes them over and the summaries count them once, from hot;
        they are listed after the others, in the same work range (their slot s as
        -1 - s).  A block with hot groups keeps the smallest gap_ref of its other groups
        (pairs.cold_gap): while that proves them apart, only its hot groups are listed (a
        touching pair's block is otherwise listed whole at every step)."""
        travel = verlet.travel
        flags = scratch.flags
        work = scratch.work
        dt = step.dt
        skip = step.skip
        start = k * PAIR_CHUNK
        stop = min(pairs.body_i.shape[0], start + PAIR_CHUNK)
        first = pairs.start[start]
        m = first
        for p in range(start, stop):
            # the pair's odometer: this step's relative displacement bound added (every
            # block, every step, skipped or not)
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
        # the evaluation, once for the groups of c and of the hot copy (one call site)
        p = start
        for q in range(first, m):
            if q == cold_end:
                p = start
            if q < cold_end:
                g = work[q]
                while g >= pairs.start[p + 1]:      # the block of g (work is in increasing order)
                    p += 1
                src = c
            else:
                g = -1 - work[q]
                while g >= pairs.hot_start[p + 1]:
                    p += 1
                src = hot
            # the pair's relative displacement bound of the step: a gap bound is worth
            # computing only when it exceeds it (else it would not skip even the next
            # step), and it tells hand-overs from approaches and separations
            bound = _relative_step_bound(geo, st, travel, src.body_i[g], src.body_j[g], dt)
            useful_gap = bound if skip else math.inf
            if edges and src.side[g] == SIDE_EDGE_EDGE:
                hit = edge_group_contact(src, g, geo, st.world_vertices, useful_gap)
            else:
                hit = vertex_group_contact(src, feats, g, geo, st.world_vertices, st.pos, st.rot, useful_gap)
            _apply_contact(geo, law, st, src, g, step, flags, bound, pairs.travel[p], hit)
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

    return evaluate_chunk


_evaluate_chunk_with_edges = _make_evaluate_chunk(True)
_evaluate_chunk_without_edges = _make_evaluate_chunk(False)


# ---------------------------------------------------------------- the step

@njit(cache=True, _nrt=False, inline='always')
def _step_status(geo, verlet, flags):
    """After a step: STATUS_NONFINITE / STATUS_LOST_CONTACT when a flag is set,
    STATUS_REBUILD when the next drift would take some active body farther than its
    limit (verlet.limit: half its skin, or its skin) from where it was at the last
    rebuild, else STATUS_OK."""
    for b in range(geo.nfree):
        if flags[b] != 0:
            return STATUS_NONFINITE if flags[b] == FLAG_NONFINITE else STATUS_LOST_CONTACT
    for b in range(geo.nfree):
        if verlet.moved[b] > verlet.limit[b] and verlet.active[b] != 0:
            return STATUS_REBUILD
    return STATUS_OK


def _make_evaluate_driver(edges):
    @njit(cache=True, parallel=True, _nrt=False)
    def evaluate_contacts(geo, law, st, c, hot, feats, pairs, step, verlet, scratch):
        """Contact geometry and forces of every group not proven apart (Eqs. 1-4),
        history updated in place, chunk by chunk in threads (_make_evaluate_chunk)."""
        npc = n_pair_chunks(pairs.body_i.shape[0])
        for k in prange(npc):
            if edges:
                _evaluate_chunk_with_edges(geo, law, st, c, hot, feats, pairs, step, verlet, scratch, np.int64(k))
            else:
                _evaluate_chunk_without_edges(geo, law, st, c, hot, feats, pairs, step, verlet, scratch,
                                              np.int64(k))
    return evaluate_contacts


@njit(cache=True, parallel=True, _nrt=False)
def _drift_parallel(geo, st, step):
    """Steps 1-3 of every free body (_drift_chunk), in threads."""
    nb = n_chunks(geo.nfree)
    for k in prange(nb):
        _drift_chunk(geo, st, step.dt, np.int64(k))


@njit(cache=True, parallel=True, _nrt=False)
def _accumulate_parallel(geo, st, c, hot, pairs):
    """Force and torque on every free body (_accumulate_chunk), in threads."""
    nb = n_chunks(geo.nfree)
    for k in prange(nb):
        _accumulate_chunk(geo, st, c, hot, pairs, np.int64(k))


@njit(cache=True, parallel=True, _nrt=False)
def _kick_check_parallel(geo, st, step, verlet, scratch):
    """Step 5, the displacement bounds and the odometers (_kick_check_chunk), in threads."""
    nb = n_chunks(geo.nfree)
    for k in prange(nb):
        _kick_check_chunk(geo, st, step, verlet, scratch.flags, np.int64(k))


@njit(cache=True, parallel=True, _nrt=False)
def _start_up_kick_parallel(geo, st, step, scratch):
    """Accelerations and angular velocities at t = 0 (_kick_chunk, half=False), in threads."""
    nb = n_chunks(geo.nfree)
    for k in prange(nb):
        _kick_chunk(geo, st, step, False, scratch.flags, np.int64(k))


# The parallel drivers: each loop over chunks in a kernel of its own, whose records are
# its own arguments (Numba's parallel lowering rebuilds a record passed into a prange loop
# only from an argument, not from a record's attribute, and not a record of records).
# They are module-level names that the step loops call: a kernel made by a factory must
# not capture another kernel (Numba's cache key would change from process to process).
# The serial variants have no drivers: their step loop runs the chunk loops itself, and
# their start-up evaluation loops over the chunks from Python (a serial scene, below
# PARALLEL_MIN_BODIES free bodies, has a handful of chunks): fewer kernels to compile.
_evaluate_parallel_edges = _make_evaluate_driver(True)
_evaluate_parallel_vertices = _make_evaluate_driver(False)


def _make_advance(parallel, edges):
    """The step loop of one variant (module docstring): the branches on the constants
    parallel and edges are pruned before typing, so a variant compiles its own kernels
    only."""

    @njit(cache=True, _nrt=False)
    def advance(geo, law, st, groups, verlet, step, scratch, n_steps):
        """Run up to n_steps steps; scratch.counts[0] is the step counter.

        Returns (status, steps_done): STATUS_REBUILD after a step when the next drift
        would take some active body farther than its limit (verlet.limit) from where it
        was at the last rebuild (the caller rebuilds the lists and calls again); STATUS_NONFINITE when
        a value is not finite; STATUS_LOST_CONTACT when a deep contact could not be
        followed (scratch.flags say which bodies).

        verlet.moved must hold displacement_since_rebuild for the state given
        (_kick_check_chunk keeps it up to date from step to step, and the odometers
        verlet.travel).  n_steps = 0 only compiles (or loads) the kernel."""
        c = groups.contacts
        hot = groups.hot
        feats = groups.features
        pairs = groups.pairs
        nb = n_chunks(geo.nfree)
        npc = n_pair_chunks(pairs.body_i.shape[0])
        for s in range(n_steps):
            if parallel:
                _drift_parallel(geo, st, step)
                if edges:
                    _evaluate_parallel_edges(geo, law, st, c, hot, feats, pairs, step, verlet, scratch)
                else:
                    _evaluate_parallel_vertices(geo, law, st, c, hot, feats, pairs, step, verlet, scratch)
                _accumulate_parallel(geo, st, c, hot, pairs)
                _kick_check_parallel(geo, st, step, verlet, scratch)
            else:
                for k in range(nb):
                    _drift_chunk(geo, st, step.dt, k)
                for k in range(npc):
                    if edges:
                        _evaluate_chunk_with_edges(geo, law, st, c, hot, feats, pairs, step, verlet, scratch, k)
                    else:
                        _evaluate_chunk_without_edges(geo, law, st, c, hot, feats, pairs, step, verlet, scratch, k)
                for k in range(nb):
                    _accumulate_chunk(geo, st, c, hot, pairs, k)
                for k in range(nb):
                    _kick_check_chunk(geo, st, step, verlet, scratch.flags, k)
            scratch.counts[0] += 1
            status = _step_status(geo, verlet, scratch.flags)
            if status != STATUS_OK:
                return status, s + 1
        return STATUS_OK, n_steps

    return advance


class StepKernels:
    """A variant's kernels: `advance` (the step loop) and the start-up evaluation
    (`initial_forces`: contacts with no history, forces, accelerations at t = 0), and
    the phases of a step one by one (`drift`, `evaluate_contacts`, `accumulate_forces`,
    `kick_and_check`, for profiling them: scripts/bench.py), each run by the parallel
    drivers or, serial, by loops over the same chunk functions."""

    def __init__(self, parallel: bool, edges: bool):
        self.parallel = parallel
        self.edges = edges
        self.advance = _make_advance(parallel, edges)
        self._evaluate_chunk = _evaluate_chunk_with_edges if edges else _evaluate_chunk_without_edges

    def drift(self, geo, st, step):
        if self.parallel:
            return _drift_parallel(geo, st, step)
        for k in range(n_chunks.py_func(int(geo.nfree))):
            _drift_chunk(geo, st, step.dt, k)

    def evaluate_contacts(self, geo, law, st, c, hot, feats, pairs, step, verlet, scratch):
        if self.parallel:
            driver = _evaluate_parallel_edges if self.edges else _evaluate_parallel_vertices
            return driver(geo, law, st, c, hot, feats, pairs, step, verlet, scratch)
        for k in range(n_pair_chunks.py_func(int(pairs.body_i.shape[0]))):
            self._evaluate_chunk(geo, law, st, c, hot, feats, pairs, step, verlet, scratch, k)

    def accumulate_forces(self, geo, st, c, hot, pairs):
        if self.parallel:
            return _accumulate_parallel(geo, st, c, hot, pairs)
        for k in range(n_chunks.py_func(int(geo.nfree))):
            _accumulate_chunk(geo, st, c, hot, pairs, k)

    def kick_and_check(self, geo, st, step, verlet, scratch):
        if self.parallel:
            return _kick_check_parallel(geo, st, step, verlet, scratch)
        for k in range(n_chunks.py_func(int(geo.nfree))):
            _kick_check_chunk(geo, st, step, verlet, scratch.flags, k)

    def initial_forces(self, geo, law, st, groups, verlet, step, scratch):
        """Contacts, forces and accelerations at t = 0 (step: dt 0, no skipping)."""
        c, hot, feats, pairs = groups
        self.evaluate_contacts(geo, law, st, c, hot, feats, pairs, step, verlet, scratch)
        self.accumulate_forces(geo, st, c, hot, pairs)
        if self.parallel:
            _start_up_kick_parallel(geo, st, step, scratch)
        else:
            for k in range(n_chunks.py_func(int(geo.nfree))):
                _kick_chunk(geo, st, step, False, scratch.flags, k)


_STEP_KERNELS = {}


def step_kernels(parallel: bool, edges: bool) -> StepKernels:
    """The kernels of a scene's variant: `parallel` (threads, from PARALLEL_MIN_BODIES
    free bodies; Simulation) and `edges` (the scene can have edge-edge groups,
    scene_has_edge_pairs).  Made once per process, compiled (or loaded from the cache) at
    the first call."""
    key = (bool(parallel), bool(edges))
    if key not in _STEP_KERNELS:
        _STEP_KERNELS[key] = StepKernels(*key)
    return _STEP_KERNELS[key]


def scene_has_edge_pairs(geo) -> bool:
    """Whether the scene can have edge-edge groups: a free body with edges and some other
    body (free or support) with edges.  Spheres (a single vertex) on plates cannot."""
    nfree = int(geo.nfree)
    edges = np.diff(geo.edge_start)
    with_edges = np.flatnonzero(edges > 0)
    return bool(np.any(with_edges < nfree) and with_edges.shape[0] >= 2)
