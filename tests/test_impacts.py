"""Every impact at the default time step (issue 19, item 1; docs/physics.md, "Impacts within
the steps"; the whole matrix: python -m dembox.accuracy.impacts, docs/accuracy.md).

References: en2 itself for a normal impact without gravity (the bilinear law gives back en2
of the energy as dt -> 0, whatever the number of points that load together), the bilinear
oscillator with gravity solved exactly (bilinear_rebound) for the drops, and the same
impact at a 50 times finer step where rotation and friction take their share.  Each case
runs at three phases of the steps against the touch (the error depends on the phase); the
tolerance is the issue's 0.5 % (measured: at most 0.005 % for spheres and flat bricks
without gravity, 0.05 % with it at kn = 1e6; 0.25-0.45 % for the corners below; before
physics version 5 up to 48 % for en2 = 0.1 and 7.5 % for en2 = 0.53)."""
from __future__ import annotations

import math

import pytest

from dembox.accuracy.impacts import ImpactCase, bilinear_rebound, measure, reference

TOLERANCE = 0.005


@pytest.mark.parametrize("case", [
    ImpactCase("sphere", "support", False, 0.1, 1e6),
    ImpactCase("sphere", "support", False, 0.53, 1e8),
    ImpactCase("sphere", "same", False, 0.25, 1e5),
    ImpactCase("sphere", "support", True, 0.53, 1e6),
    ImpactCase("brick_flat", "support", True, 0.13, 1e5),
    ImpactCase("brick_flat", "same", False, 0.9, 1e7),
    ImpactCase("brick_edge", "support", False, 0.53, 1e6),
    ImpactCase("brick_corner", "same", False, 0.53, 1e6),
], ids=lambda c: c.label)
def test_restitution_at_the_default_step_is_within_half_a_percent(case):
    ref = reference(case)
    for phase in (0.13, 0.47, 0.81):
        e2, dt, steps = measure(case, phase)
        assert abs(e2 - ref) <= TOLERANCE * ref, (phase, e2, ref, steps)


def test_bilinear_rebound_is_the_converged_drop():
    """The exact rebound of a mass landing with gravity on the bilinear law against an
    independent integration of the same oscillator (scipy, tolerances 1e-12): to 1e-7."""
    from scipy.integrate import solve_ivp
    m, k, en2, g, v = 0.0071, 1.0e4, 0.25, 9.81, 1.0

    def loading(t, y):
        return [y[1], g - k * y[0] / m]

    def peak(t, y):
        return y[1]
    peak.terminal, peak.direction = True, -1
    a = solve_ivp(loading, (0, 1), [0.0, v], events=peak, rtol=1e-12, atol=1e-15)
    h_peak = a.y_events[0][0][0]

    def unloading(t, y):
        return [y[1], g - en2 * k * y[0] / m]

    def touch(t, y):
        return y[0]
    touch.terminal, touch.direction = True, -1
    b = solve_ivp(unloading, (0, 1), [h_peak, 0.0], events=touch, rtol=1e-12, atol=1e-15)
    v_out = b.y_events[0][0][1]
    assert bilinear_rebound(m, k, en2, g, v) == pytest.approx(v_out ** 2 / v ** 2, rel=1e-7)
    assert bilinear_rebound(m, k, en2, 0.0, v) == pytest.approx(en2, rel=1e-12)
    assert math.isfinite(h_peak)
