"""The contact law of the paper (Section 2.2), whole: forces, their history, energies.

Nothing else in dembox computes a force or an energy of a contact: the step
(loop._apply_contact), the history transfer at a list rebuild (history._retire) and the
energy budget of a run (Simulation.energies) call the functions below.

Normal (Eqs. 1-3), bilinear with history.  While the overlap h grows the force is
loaded incrementally, dfn = kn dh; when it shrinks the force is on the unloading line
through the origin, fn = en2 kn h.  en2 is the ratio of the energy given back to the
energy stored in a normal impact.  A contact that takes over an existing overlap
(docs/physics.md, "Hand-overs") starts on the unloading line: `takeover_force`.

Within the steps (physics version 5; docs/physics.md, "Impacts within the steps").  The
force a step applies, `fn_applied`, is the law's fn except at the steps where an impact
starts, turns from loading to unloading or opens: there velocity-Verlet's kick of a whole
step is corrected for where the event falls within it (`normal_step`, which dispatches to
`entry_force`, `entry_residual`, `reversal_force` and `exit_force`).  The law's fn stays
the history.  A sliding contact's tangential force follows the applied normal force
(`applied_tangential_force`), its stored force the law's.

Tangential (Eq. 4), incremental.  Before the increment the stored force is turned with
the contact frame, which rotates with the bodies: into the new tangent plane with its
magnitude kept (the tilt of the normal: `tangent_plane_force`), then about the new normal
by the pair's mean spin about it over the step, dt (w_i + w_j) / 2 . n (`spin_about_normal`;
objectivity: a pair turned rigidly keeps its force and turns it with itself); then
ft -= kt dht, with dht the tangential relative displacement of the step (tangential
relative velocity times dt), capped by Coulomb's mu fn: `tangential_force`.

Energy, per contact and per step (trapezoidal work):
* recoverable elastic energy: normal en2 kn h^2 / 2 (what unloading now would return,
  `normal_elastic_energy`), tangential |ft|^2 / (2 kt) (`tangential_elastic_energy`);
* normal dissipation: the work of fn over dh less the change of the normal elastic
  energy (the hysteresis of the loading/unloading cycle: `normal_dissipation`);
* friction dissipation: the work of -ft over dht less the change of the tangential
  elastic energy (zero while sticking, the slip work at the Coulomb cap: returned by
  `tangential_force`);
* a contact that opens (or whose group is dropped at a rebuild) still holds at most one
  step's worth of elastic energy: counted as dissipated (`opening_energy`), or, for the
  normal part of a hand-back, as taken back from the energy the model added.

The run-wide energy accumulators are the slots E_* of one float64 array: the
energies of the groups that disappear at rebuilds, body-body and body-support apart
(`energy_slot`).

`Simulation.energies` sums the contacts' terms with `contact_energy_sums`, which calls
the same `normal_elastic_energy` and `tangential_elastic_energy` as the kernels.
"""
import math

from numba import njit

# run-wide energy accumulator slots (J): the groups dropped at rebuilds
E_DISS_NORMAL_BB = 0
E_DISS_NORMAL_BS = 1
E_DISS_FRICTION_BB = 2
E_DISS_FRICTION_BS = 3
E_ADDED_HANDOVER_BB = 4
E_ADDED_HANDOVER_BS = 5
N_ENERGY_ACC = 6


@njit(cache=True, _nrt=False, inline="always")
def energy_slot(body_body_slot, support):
    """The accumulator slot of an energy term (E_*_BB) for a body-support contact when
    support is True (the _BS slot follows each _BB slot)."""
    return body_body_slot + 1 if support else body_body_slot


# ---------------------------------------------------------------- normal law (Eqs. 1-3)

@njit(cache=True, _nrt=False, inline="always")
def normal_force(fn_old, h_old, h_new, kn, en2):
    """Bilinear normal force (N) at overlap h_new (m) from the previous force fn_old at
    overlap h_old: loading fn_old + kn (h_new - h_old) while the overlap grows, the
    unloading line en2 kn h_new when it shrinks.  A new contact: h_old = fn_old = 0."""
    if h_new >= h_old:
        return fn_old + kn * (h_new - h_old)
    return en2 * kn * h_new


# ---------------------------------------------------------------- the law within the steps

@njit(cache=True, _nrt=False)
def _root_nearest(a2, a1, a0, guess):
    """The root of a2 x^2 + a1 x + a0 = 0 nearest to guess (the linearised root); guess
    when there is no real root or a2 is 0."""
    disc = a1 * a1 - 4.0 * a2 * a0
    if a2 == 0.0 or disc < 0.0:
        return guess
    q = -0.5 * (a1 + math.copysign(math.sqrt(disc), a1))     # the stable pair of roots
    r1 = q / a2
    r2 = a0 / q if q != 0.0 else r1
    return r1 if abs(r1 - guess) <= abs(r2 - guess) else r2


@njit(cache=True, _nrt=False)
def entry_force(fn, h, h_before):
    """The force (N) applied at a contact's first step, fn = kn h on the law (h its overlap,
    h_before < 0 the overlap the approach gives one step earlier): fn (1 + s) / 2, s =
    h / (h - h_before) the fraction of the step spent in contact, so that the step's kick
    does the work of a contact that started within it (docs/physics.md, "Impacts within
    the steps")."""
    s = h / (h - h_before)
    return 0.5 * (1.0 + s) * fn


@njit(cache=True, _nrt=False)
def entry_residual(fn, fn_old, applied_old, h_prev, h_old, h, kn):
    """The force (N) applied at a contact's second step when it still loads (fn on the
    law): fn plus what the first step's correction (entry_force, from the step before's
    relative velocity) missed of the entry's energy balance once this step's overlap h is
    known.  h_prev < 0: the first step's h_before; h_old, fn_old, applied_old: its
    overlap, law force and applied force.  Bounded by the first step's correction, and
    made only while the approach goes on at about the same rate (this step's overlap
    change within a factor 2 of the first's): the first step's correction assumed it."""
    d_old = h_old - h_prev
    d_new = h - h_old
    deviation = applied_old - fn_old
    residual = 0.5 * kn * h_old * h_prev - 0.5 * deviation * (d_old + d_new)
    if not (0.5 * d_old <= d_new <= 2.0 * d_old):
        return fn
    extra = residual / d_new
    limit = abs(deviation)
    return fn + min(max(extra, -limit), limit)


@njit(cache=True, _nrt=False)
def reversal_force(fn, fn_old, applied_old, h_prev, h_old, h, kn, en2, min_response, external_share):
    """The force (N) applied at the step where the overlap first shrinks after growing
    (h < h_old >= h_prev): the unloading line's fn = en2 kn h plus the correction that
    gives the contact the energy it would have had had it turned at its true peak, inside
    the last step, instead of at the sample h_old.

    The step's kinematics stand in for the masses: h_prev, h_old, h are the last three
    overlaps, applied_old the force applied at h_old (the overlap's second difference
    is -dt^2 applied_old / m: m, the contact's apparent mass, includes whatever shares
    the body).  From them the contact's discrete energy at h_old (velocity-Verlet's
    invariant m u_- u_+ / 2 + the loading potential), hence the peak h_peak the loading
    line would have reached, and the correction that makes the invariant drop by
    exactly the loss of a turn at h_peak, (loading potential - en2 kn h_peak^2 / 2).
    fn_old: the law's force at h_old (on the loading line).  The correction is bounded
    by the drop of the force at the turn, D = fn_old - en2 kn h_old: within [-2 D, D].

    Only an impact is corrected, a turn that the contact's own force drives: the
    overlap's second difference must be at least half of what this force alone does to
    the pair, min_response = dt^2 (1/m_i + 1/m_j) per newton (the smallest response: a
    lever arm only adds to it).  A contact at rest, whose overlap the other forces on
    the bodies move back and forth, keeps the plain law.  external_share (m): the part
    of the second difference that the contact's normal force did not make: its own
    tangential force at h_old (-dt^2 n . M f_t, M the pair's mobility at the contact
    point: through the bodies' rotation a tangential force moves the overlap too) and
    gravity against a support (-dt^2 n . g), left out of the apparent mass and carried
    into the next step's prediction."""
    d_old = h_old - h_prev
    d_new = h - h_old
    curvature = d_new - d_old - external_share   # the own normal force's part, < 0
    drop = fn_old - en2 * kn * h_old
    if not (applied_old > 0.0 and drop > 0.0 and -curvature >= 0.5 * min_response * applied_old
            and d_new - d_old < 0.0):
        return fn
    kinetic = -0.5 * applied_old * d_old * d_new / curvature          # <= 0 across the peak
    to_peak = (-fn_old + math.sqrt(max(fn_old * fn_old + 2.0 * kn * kinetic, 0.0))) / kn
    h_peak = h_old + to_peak
    balance = (-0.5 * d_new * (applied_old + fn) + 0.5 * en2 * kn * (h * h - h_peak * h_peak)
               + kinetic)
    a2 = curvature / applied_old
    a1 = 2.0 * d_new + external_share + curvature * fn / applied_old
    a0 = -2.0 * balance
    correction = _root_nearest(a2, a1, a0, -a0 / a1)
    return fn + min(max(correction, -2.0 * drop), drop)


@njit(cache=True, _nrt=False)
def exit_force(fn, applied_old, h_prev, h_old, h, min_response, external_share):
    """The force (N) applied at an unloading step (h < h_old < h_prev, fn = en2 kn h on
    the law) after which the contact opens: the last kick cut to the part of the step
    still in contact, so that it does not push for the whole step (the mirror of
    entry_force).  The next overlap is predicted from the last three and the force
    applied at h_old (the apparent mass, as in reversal_force; a straight line when
    the last step's second difference is less than half of min_response times that
    force; external_share as in reversal_force, gravity's part only); fn when it stays
    positive.  The result is within [0, fn]."""
    d_old = h - h_old
    response = 0.0                                  # next overlap change per newton
    if applied_old > 0.0:
        response = ((h - h_old) - (h_old - h_prev) - external_share) / applied_old
        if response > -0.5 * min_response:
            response = 0.0
    h_next = h + d_old + external_share + response * fn
    if not (h_next < 0.0 and d_old < 0.0):
        return fn
    a2 = response
    a1 = 2.0 * (d_old + response * fn) + external_share
    a0 = fn * h_next
    correction = _root_nearest(a2, a1, a0, -a0 / a1)
    return fn + min(max(correction, -fn), 0.0)


@njit(cache=True, _nrt=False)
def normal_step(fn_old, applied_old, h_prev, h_old, h, kn, en2, approach, new, min_response, external_share):
    """The normal law over one step, with the corrections of the steps that contain an
    event of the impact (the start, the turn from loading to unloading, the opening).

    new: the contact was open at the last step (fn_old, applied_old, h_old are then 0);
    approach: the overlap the step's relative motion made, dt times the relative normal
    velocity towards each other (m; for a new contact, h - approach is the overlap one
    step earlier); h_old, h_prev: the overlaps one and two steps back; min_response: dt^2
    (1/m_i + 1/m_j) (m/N), what a newton of the contact's force alone does to the second
    difference of the overlap at least; external_share: what gravity against a support
    and, at a turn, the contact's tangential force did to it (reversal_force).

    Returns (fn, applied, h_kept): the law's force at h (the next step's fn_old), the
    force applied in this step's kick, and the overlap to keep as the next step's
    h_prev."""
    if new:
        fn = kn * h
        h_before = h - approach
        if h_before < 0.0 and h > 0.0:
            return fn, entry_force(fn, h, h_before), h_before
        return fn, fn, 0.0
    fn = normal_force(fn_old, h_old, h, kn, en2)
    if h >= h_old:
        if h_prev < 0.0:
            return fn, entry_residual(fn, fn_old, applied_old, h_prev, h_old, h, kn), h_old
        return fn, fn, h_old
    if h_old >= h_prev:
        return fn, reversal_force(fn, fn_old, applied_old, h_prev, h_old, h, kn, en2, min_response,
                                  external_share), h_old
    return fn, exit_force(fn, applied_old, h_prev, h_old, h, min_response, external_share), h_old


@njit(cache=True, _nrt=False, inline="always")
def takeover_force(h, kn, en2, from_zero):
    """Normal force (N) of a contact that takes over the overlap h (m) of another group
    (or of none): on the unloading line, like the contact it continues ([simulation]
    handover = "unloading"), or zero, to load from there (from_zero: "loading", the
    paper's and Rockable's)."""
    if from_zero:
        return 0.0
    return en2 * kn * h


@njit(cache=True, _nrt=False, inline="always")
def normal_elastic_energy(h, kn, en2):
    """Recoverable normal elastic energy (J) at overlap h (m): what unloading from h
    gives back, the area under the unloading line, en2 kn h^2 / 2."""
    return 0.5 * en2 * kn * h * h


@njit(cache=True, _nrt=False, inline="always")
def normal_dissipation(fn_old, h_old, fn, h, kn, en2):
    """Energy (J) dissipated by the normal law in a step from (h_old, fn_old) to (h, fn):
    the trapezoidal work of the force over dh less the change of the normal elastic
    energy."""
    return (0.5 * (fn_old + fn) * (h - h_old)
            - (normal_elastic_energy(h, kn, en2) - normal_elastic_energy(h_old, kn, en2)))


# ---------------------------------------------------------------- tangential law (Eq. 4)

@njit(cache=True, _nrt=False, inline="always")
def tangential_elastic_energy(fx, fy, fz, kt):
    """Elastic energy (J) stored by the tangential force f (N): |f|^2 / (2 kt)."""
    return (fx * fx + fy * fy + fz * fz) / (2.0 * kt)


@njit(cache=True, _nrt=False, inline="always")
def tangent_plane_force(tx, ty, tz, nx, ny, nz):
    """The stored tangential force t turned into the tangent plane of the new unit
    normal n, its magnitude kept; returns (t'x, t'y, t'z, |t|^2)."""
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
    return tx, ty, tz, old_mag2


@njit(cache=True, _nrt=False, inline="always")
def spin_about_normal(tx, ty, tz, nx, ny, nz, angle):
    """t (in the tangent plane of the unit normal n) turned by `angle` (rad) about n:
    t cos(angle) + (n x t) sin(angle); its magnitude kept."""
    if angle == 0.0:
        return tx, ty, tz
    c = math.cos(angle)
    s = math.sin(angle)
    cx = ny * tz - nz * ty
    cy = nz * tx - nx * tz
    cz = nx * ty - ny * tx
    return c * tx + s * cx, c * ty + s * cy, c * tz + s * cz


@njit(cache=True, _nrt=False, inline="always")
def tangential_force(tx, ty, tz, nx, ny, nz, vx, vy, vz, dt, kt, mu, fn, spin):
    """Incremental Coulomb law: the new tangential force (N) and the friction
    dissipation (J) of the step.

    t: the stored force (N), n: the new unit normal, v: the relative velocity of the
    contact point (m/s, i's material point less j's), dt: the step (s), kt (N/m), mu,
    fn: the new normal force (N), spin: the pair's mean rotation about n over the step
    (rad, dt (w_i + w_j) / 2 . n).  The stored force is first turned with the contact
    frame (tangent_plane_force, then spin_about_normal), then loaded by -kt times the
    tangential displacement v_t dt and capped at mu fn.  Returns (fx, fy, fz, dissipated): the
    work done on the contact (trapezoidal) less the change of the tangential elastic
    energy, 0 while sticking (to rounding), the slip work at the cap.  Without a
    tangential law (kt or mu not positive): no force, nothing dissipated."""
    if not (kt > 0.0 and mu > 0.0):
        return 0.0, 0.0, 0.0, 0.0
    tx, ty, tz, old_mag2 = tangent_plane_force(tx, ty, tz, nx, ny, nz)
    tx, ty, tz = spin_about_normal(tx, ty, tz, nx, ny, nz, spin)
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
    dissipated = work_on_contact - ((fx * fx + fy * fy + fz * fz) - old_mag2) / (2.0 * kt)
    return fx, fy, fz, dissipated


@njit(cache=True, _nrt=False)
def applied_tangential_force(fx, fy, fz, fn, applied, mu, slip_x, slip_y, slip_z, first):
    """The tangential force (N) the step applies, and the friction dissipation (J) it adds.

    f: the stored force (tangential_force, capped at mu fn with the law's fn: the history
    never follows the one-step corrections of the normal force); fn, applied: the normal
    law's force and the force applied (normal_step); slip: the step's tangential
    displacement (m); first: the contact's first step.  While the contact slides (|f| at
    the cap) at a step whose applied normal force is not the law's, the applied tangential
    force is f applied / fn, so that a sliding impact's tangential impulse is mu times its
    normal impulse; at the first step, sliding or not, too (the tangential spring starts
    within the step as the normal one does: entry_force); the work of the difference on
    the contact is dissipated by friction.  Otherwise f itself."""
    if applied == fn or not (fn > 0.0 and mu > 0.0):
        return fx, fy, fz, 0.0
    cap = mu * fn
    if not first and fx * fx + fy * fy + fz * fz < (cap * (1.0 - 1.0e-9)) ** 2:
        return fx, fy, fz, 0.0
    ratio = max(applied, 0.0) / fn
    work = -(ratio - 1.0) * (fx * slip_x + fy * slip_y + fz * slip_z)
    return ratio * fx, ratio * fy, ratio * fz, work


@njit(cache=True, _nrt=False)
def contact_energy_sums(body_i, body_j, kind, material, overlap, ft, diss_normal, diss_friction, added_handover,
                        body_material, kn, en2, kt, nfree):
    """The contacts' energy terms of Simulation.energies (J), body-body and body-support
    apart, in one pass: (elastic normal, elastic tangential, dissipated normal, dissipated
    friction, added at take-overs) x (body-body, body-support), ten numbers, the stored
    per-group dissipation and additions of every group, the elastic energies of the
    touching ones (normal_elastic_energy, tangential_elastic_energy).  body_material: the
    bodies' materials; material: a group's terrain triangle's (-1: j's own)."""
    el_n_bb = el_n_bs = el_t_bb = el_t_bs = 0.0
    d_n_bb = d_n_bs = d_f_bb = d_f_bs = 0.0
    a_bb = a_bs = 0.0
    for g in range(body_i.shape[0]):
        support = body_j[g] >= nfree
        en = 0.0
        et = 0.0
        if kind[g] != 0:
            mi = body_material[body_i[g]]
            mj = material[g] if material[g] >= 0 else body_material[body_j[g]]
            en = normal_elastic_energy(overlap[g], kn[mi, mj], en2[mi, mj])
            if kt[mi, mj] > 0.0:
                et = tangential_elastic_energy(ft[g, 0], ft[g, 1], ft[g, 2], kt[mi, mj])
        if support:
            el_n_bs += en
            el_t_bs += et
            d_n_bs += diss_normal[g]
            d_f_bs += diss_friction[g]
            a_bs += added_handover[g]
        else:
            el_n_bb += en
            el_t_bb += et
            d_n_bb += diss_normal[g]
            d_f_bb += diss_friction[g]
            a_bb += added_handover[g]
    return el_n_bb, el_n_bs, el_t_bb, el_t_bs, d_n_bb, d_n_bs, d_f_bb, d_f_bs, a_bb, a_bs


# ---------------------------------------------------------------- a contact that opens

@njit(cache=True, _nrt=False, inline="always")
def opening_energy(h, fx, fy, fz, kn, en2, kt):
    """The elastic energy (J) that a contact still holds when it opens or its group is
    dropped, at overlap h with tangential force f: (normal, tangential); the caller
    books it as dissipated (or the normal part of a hand-back as taken back)."""
    tangential = tangential_elastic_energy(fx, fy, fz, kt) if kt > 0.0 else 0.0
    return normal_elastic_energy(h, kn, en2), tangential
