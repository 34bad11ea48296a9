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
"""
import math

import numpy as np
from numba import njit

from .contact_law import normal_elastic_energy, normal_force
from .detection import build_pairs, narrow_phase_pair, pairs_outdated
from .geometry import quat_multiply, quat_to_matrix_into

STATUS_OK = 0
STATUS_GROW_CONTACTS = 1
STATUS_GROW_PAIRS = 2
STATUS_NONFINITE = 3

# energy accumulator slots (J)
E_DISS_NORMAL_BB = 0
E_DISS_NORMAL_BS = 1
E_DISS_FRICTION_BB = 2
E_DISS_FRICTION_BS = 3
N_ENERGY_ACC = 4


@njit(cache=True)
def update_world_geometry(geo, st, first, last):
    """Rotation matrices, world vertices and face normals of bodies first..last-1."""
    for b in range(first, last):
        quat_to_matrix_into(st.quat[b], st.rot[b])
        R = st.rot[b]
        for v in range(geo.vert_start[b], geo.vert_start[b + 1]):
            x, y, z = geo.body_vertices[v, 0], geo.body_vertices[v, 1], geo.body_vertices[v, 2]
            for k in range(3):
                st.world_vertices[v, k] = st.pos[b, k] + R[k, 0] * x + R[k, 1] * y + R[k, 2] * z
        for f in range(geo.face_start[b], geo.face_start[b + 1]):
            x, y, z = geo.body_normals[f, 0], geo.body_normals[f, 1], geo.body_normals[f, 2]
            for k in range(3):
                st.world_normals[f, k] = R[k, 0] * x + R[k, 1] * y + R[k, 2] * z


@njit(cache=True)
def angular_velocity_from_momentum(geo, st, b, lx, ly, lz):
    """w = R I*^-1 R^T L for body b (world frame)."""
    R = st.rot[b]
    bx = R[0, 0] * lx + R[1, 0] * ly + R[2, 0] * lz
    by = R[0, 1] * lx + R[1, 1] * ly + R[2, 1] * lz
    bz = R[0, 2] * lx + R[1, 2] * ly + R[2, 2] * lz
    bx *= geo.inv_inertia[b, 0]
    by *= geo.inv_inertia[b, 1]
    bz *= geo.inv_inertia[b, 2]
    return (R[0, 0] * bx + R[0, 1] * by + R[0, 2] * bz,
            R[1, 0] * bx + R[1, 1] * by + R[1, 2] * bz,
            R[2, 0] * bx + R[2, 1] * by + R[2, 2] * bz)


@njit(cache=True)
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


@njit(cache=True)
def _key_less(cb_a, a, cb_b, b):
    if cb_a.body_i[a] != cb_b.body_i[b]:
        return cb_a.body_i[a] < cb_b.body_i[b]
    if cb_a.body_j[a] != cb_b.body_j[b]:
        return cb_a.body_j[a] < cb_b.body_j[b]
    return cb_a.key[a] < cb_b.key[b]


@njit(cache=True)
def _key_equal(cb_a, a, cb_b, b):
    return (cb_a.body_i[a] == cb_b.body_i[b] and cb_a.body_j[a] == cb_b.body_j[b]
            and cb_a.key[a] == cb_b.key[b])


@njit(cache=True)
def _release(geo, law, prev, p, energy):
    """A contact that opened: its remaining elastic energy counts as dissipated."""
    i = prev.body_i[p]
    j = prev.body_j[p]
    mi = geo.material[i]
    mj = geo.material[j]
    support = j >= geo.nfree
    en = normal_elastic_energy(prev.overlap[p], law.kn[mi, mj], law.en2[mi, mj])
    et = 0.0
    kt = law.kt[mi, mj]
    if kt > 0.0:
        et = (prev.ft[p, 0] ** 2 + prev.ft[p, 1] ** 2 + prev.ft[p, 2] ** 2) / (2.0 * kt)
    if support:
        energy[E_DISS_NORMAL_BS] += en
        energy[E_DISS_FRICTION_BS] += et
    else:
        energy[E_DISS_NORMAL_BB] += en
        energy[E_DISS_FRICTION_BB] += et


@njit(cache=True)
def contact_forces(geo, law, st, cur, n_cur, prev, n_prev, dt, energy):
    """Forces of the contacts cur[0:n_cur] with the history of prev[0:n_prev].

    Both lists are sorted by (i, j, key): history is matched by a merge.  Forces
    and torques are summed serially in contact order (deterministic)."""
    nbody = geo.radius.shape[0]
    for b in range(nbody):
        st.force[b, 0] = 0.0
        st.force[b, 1] = 0.0
        st.force[b, 2] = 0.0
        st.torque[b, 0] = 0.0
        st.torque[b, 1] = 0.0
        st.torque[b, 2] = 0.0
    p = 0
    for c in range(n_cur):
        while p < n_prev and _key_less(prev, p, cur, c):
            _release(geo, law, prev, p, energy)
            p += 1
        fn_old = 0.0
        h_old = 0.0
        tx = ty = tz = 0.0
        if p < n_prev and _key_equal(prev, p, cur, c):
            fn_old = prev.fn[p]
            h_old = prev.overlap[p]
            tx, ty, tz = prev.ft[p, 0], prev.ft[p, 1], prev.ft[p, 2]
            p += 1
        i = cur.body_i[c]
        j = cur.body_j[c]
        mi = geo.material[i]
        mj = geo.material[j]
        kn = law.kn[mi, mj]
        en2 = law.en2[mi, mj]
        kt = law.kt[mi, mj]
        mu = law.mu[mi, mj]
        nx, ny, nz = cur.normal[c, 0], cur.normal[c, 1], cur.normal[c, 2]
        h = cur.overlap[c]
        fn = normal_force(fn_old, h_old, h, kn, en2)
        dissipated_normal = (0.5 * (fn_old + fn) * (h - h_old)
                             - (normal_elastic_energy(h, kn, en2) - normal_elastic_energy(h_old, kn, en2)))
        # tangential law
        fx = fy = fz = 0.0
        dissipated_friction = 0.0
        if kt > 0.0 and mu > 0.0:
            # stored force turned into the new tangent plane, magnitude kept
            old_mag2 = tx * tx + ty * ty + tz * tz
            if old_mag2 > 0.0:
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
            px, py, pz = cur.point[c, 0], cur.point[c, 1], cur.point[c, 2]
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
            dissipated_friction = work_on_contact - ((fx * fx + fy * fy + fz * fz)
                                                     - (tx * tx + ty * ty + tz * tz)) / (2.0 * kt)
        cur.fn[c] = fn
        cur.ft[c, 0] = fx
        cur.ft[c, 1] = fy
        cur.ft[c, 2] = fz
        if j >= geo.nfree:
            energy[E_DISS_NORMAL_BS] += dissipated_normal
            energy[E_DISS_FRICTION_BS] += dissipated_friction
        else:
            energy[E_DISS_NORMAL_BB] += dissipated_normal
            energy[E_DISS_FRICTION_BB] += dissipated_friction
        Fx = fn * nx + fx
        Fy = fn * ny + fy
        Fz = fn * nz + fz
        px, py, pz = cur.point[c, 0], cur.point[c, 1], cur.point[c, 2]
        rix, riy, riz = px - st.pos[i, 0], py - st.pos[i, 1], pz - st.pos[i, 2]
        rjx, rjy, rjz = px - st.pos[j, 0], py - st.pos[j, 1], pz - st.pos[j, 2]
        st.force[i, 0] += Fx
        st.force[i, 1] += Fy
        st.force[i, 2] += Fz
        st.force[j, 0] -= Fx
        st.force[j, 1] -= Fy
        st.force[j, 2] -= Fz
        st.torque[i, 0] += riy * Fz - riz * Fy
        st.torque[i, 1] += riz * Fx - rix * Fz
        st.torque[i, 2] += rix * Fy - riy * Fx
        st.torque[j, 0] -= rjy * Fz - rjz * Fy
        st.torque[j, 1] -= rjz * Fx - rjx * Fz
        st.torque[j, 2] -= rjx * Fy - rjy * Fx
    while p < n_prev:
        _release(geo, law, prev, p, energy)
        p += 1


@njit(cache=True)
def detect_contacts(geo, st, pairs, n_pairs, cb, scratch):
    n = 0
    for k in range(n_pairs):
        n = narrow_phase_pair(pairs.pair_i[k], pairs.pair_j[k], geo, st.pos, st.world_vertices,
                              st.world_normals, cb, n, scratch)
    return n


@njit(cache=True)
def refresh_pairs(geo, st, pairs, n_pairs, skin, force):
    """Rebuild the Verlet list when a body moved more than skin / 2 (or when forced)."""
    if force or n_pairs < 0 or pairs_outdated(geo.nfree, st.pos, pairs.ref_pos, skin):
        return build_pairs(geo, st.pos, st.world_vertices, st.world_normals, skin,
                           pairs.pair_i, pairs.pair_j, pairs.ref_pos), True
    return n_pairs, False


@njit(cache=True)
def finish_step_kinematics(geo, st, gravity, dt, half):
    """Second half of the step (or the start-up evaluation when half is False)."""
    for b in range(geo.nfree):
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


@njit(cache=True)
def all_finite(geo, st):
    for b in range(geo.nfree):
        for k in range(3):
            if not (math.isfinite(st.pos[b, k]) and math.isfinite(st.vel[b, k])
                    and math.isfinite(st.angvel[b, k])):
                return False
    return True


@njit(cache=True)
def advance(geo, law, st, pairs, cbs, counts, gravity, dt, skin, n_steps, energy, scratch):
    """Run up to n_steps steps.  counts = [n_contacts, n_pairs, current buffer, steps, rebuilds].

    Returns (status, steps_done).  Stops early, at a step boundary, when a
    buffer is more than half full (the caller grows it and calls again) or when
    a value is not finite."""
    for s in range(n_steps):
        n_contacts = counts[0]
        n_pairs = counts[1]
        cur_index = counts[2]
        prev = cbs[cur_index]
        cur = cbs[1 - cur_index]
        if 2 * n_contacts > cur.body_i.shape[0]:
            return STATUS_GROW_CONTACTS, s
        if 2 * n_pairs > pairs.pair_i.shape[0]:
            return STATUS_GROW_PAIRS, s
        # 1-3: drift
        for b in range(geo.nfree):
            for k in range(3):
                st.vel[b, k] += 0.5 * dt * st.acc[b, k]
                st.pos[b, k] += dt * st.vel[b, k]
            q = st.quat[b]
            w = st.angvel[b]
            wd = st.angacc[b]
            # q' = w * q / 2 ; q'' = w' * q / 2 + w * (w * q) / 4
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
            q[0] = n0 * inv
            q[1] = n1 * inv
            q[2] = n2 * inv
            q[3] = n3 * inv
            for k in range(3):
                st.angmom[b, k] += 0.5 * dt * st.torque[b, k]
        update_world_geometry(geo, st, 0, geo.nfree)
        for b in range(geo.nfree):
            wx, wy, wz = angular_velocity_from_momentum(geo, st, b, st.angmom[b, 0], st.angmom[b, 1],
                                                        st.angmom[b, 2])
            st.angvel_half[b, 0] = wx
            st.angvel_half[b, 1] = wy
            st.angvel_half[b, 2] = wz
        # 4: contacts and forces
        n_pairs, rebuilt = refresh_pairs(geo, st, pairs, n_pairs, skin, False)
        if rebuilt:
            counts[4] += 1
        counts[1] = n_pairs
        if n_pairs > pairs.pair_i.shape[0]:
            return STATUS_GROW_PAIRS, s  # cannot happen with the half-full rule, kept as a guard
        n_new = detect_contacts(geo, st, pairs, n_pairs, cur, scratch)
        if n_new > cur.body_i.shape[0]:
            return STATUS_GROW_CONTACTS, s
        contact_forces(geo, law, st, cur, n_new, prev, n_contacts, dt, energy)
        counts[0] = n_new
        counts[2] = 1 - cur_index
        # 5: kick
        finish_step_kinematics(geo, st, gravity, dt, True)
        counts[3] += 1
        if not all_finite(geo, st):
            return STATUS_NONFINITE, s + 1
    return STATUS_OK, n_steps


@njit(cache=True)
def initialise(geo, law, st, pairs, cbs, counts, gravity, skin, energy, scratch):
    """Forces, accelerations and contacts at t = 0 (contacts start with no history)."""
    update_world_geometry(geo, st, 0, geo.radius.shape[0])
    for b in range(geo.nfree):
        st.angvel_half[b, 0] = st.angvel[b, 0]
        st.angvel_half[b, 1] = st.angvel[b, 1]
        st.angvel_half[b, 2] = st.angvel[b, 2]
    n_pairs, _ = refresh_pairs(geo, st, pairs, -1, skin, True)
    counts[1] = n_pairs
    if n_pairs > pairs.pair_i.shape[0]:
        return STATUS_GROW_PAIRS
    cur = cbs[1 - counts[2]]
    prev = cbs[counts[2]]
    n_new = detect_contacts(geo, st, pairs, n_pairs, cur, scratch)
    if n_new > cur.body_i.shape[0]:
        return STATUS_GROW_CONTACTS
    contact_forces(geo, law, st, cur, n_new, prev, 0, 0.0, energy)
    counts[0] = n_new
    counts[2] = 1 - counts[2]
    finish_step_kinematics(geo, st, gravity, 0.0, False)
    return STATUS_OK
