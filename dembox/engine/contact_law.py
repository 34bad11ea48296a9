"""Contact force laws of the paper (Section 2.2).

Normal (Eqs. 1-3), bilinear with history: while the overlap h grows the force
is loaded incrementally, dfn = kn * dh; when it shrinks the force is
fn = en2 * kn * h (the unloading line through the origin).  en2 is the ratio of
the energy given back to the energy stored in a normal impact.

Tangential (Eq. 4): incremental elastic force ft -= kt * dht from the sliding
displacement dht = (tangential relative velocity) * dt, capped by Coulomb's
mu * fn.  Before the increment the stored force is turned into the new tangent
plane with its magnitude kept (the contact frame rotates with the bodies).

Energy bookkeeping, per contact and per step (trapezoidal work):
* recoverable elastic energy: normal en2 * kn * h^2 / 2 (what unloading now
  would return), tangential |ft|^2 / (2 kt);
* normal dissipation: the work fn dh done on the contact minus the change of
  the normal elastic energy (the hysteresis of the loading/unloading cycle);
* friction dissipation: the work -ft . dht done on the contact minus the change
  of the tangential elastic energy (zero while sticking, the slip work when the
  Coulomb cap is reached).
* when a contact opens, whatever elastic energy it still held (at most one
  step's worth) is counted as dissipated.
"""
import math

from numba import njit


@njit(cache=True, _nrt=False)
def normal_force(fn_old, h_old, h_new, kn, en2):
    """Bilinear normal force (Eqs. 1-2); h_old = fn_old = 0 for a new contact."""
    if h_new >= h_old:
        return fn_old + kn * (h_new - h_old)
    return en2 * kn * h_new


@njit(cache=True, _nrt=False)
def normal_elastic_energy(h, kn, en2):
    return 0.5 * en2 * kn * h * h
