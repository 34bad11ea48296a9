"""The contact law of the paper (Section 2.2), whole: forces, their history, energies.

Nothing else in dembox computes a force or an energy of a contact: the step
(loop._evaluate_group), the history transfer at a list rebuild (history._retire) and the
energy budget of a run (Simulation.energies) call the functions below.

Normal (Eqs. 1-3), bilinear with history.  While the overlap h grows the force is
loaded incrementally, dfn = kn dh; when it shrinks the force is on the unloading line
through the origin, fn = en2 kn h.  en2 is the ratio of the energy given back to the
energy stored in a normal impact.  A contact that takes over an existing overlap
(docs/physics.md, "Hand-overs") starts on the unloading line: `takeover_force`.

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

The scalar functions are also plain Python arithmetic: `Simulation.energies` applies
`normal_elastic_energy.py_func` and `tangential_elastic_energy.py_func` to whole numpy
arrays, the same expression, element by element, as the kernels.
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


@njit(cache=True, _nrt=False, inline="always")
def takeover_force(h, kn, en2):
    """Normal force (N) of a contact that takes over the overlap h (m) of another group
    (or of none): on the unloading line, like the contact it continues."""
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


# ---------------------------------------------------------------- a contact that opens

@njit(cache=True, _nrt=False, inline="always")
def opening_energy(h, fx, fy, fz, kn, en2, kt):
    """The elastic energy (J) that a contact still holds when it opens or its group is
    dropped, at overlap h with tangential force f: (normal, tangential); the caller
    books it as dissipated (or the normal part of a hand-back as taken back)."""
    tangential = tangential_elastic_energy(fx, fy, fz, kt) if kt > 0.0 else 0.0
    return normal_elastic_energy(h, kn, en2), tangential
