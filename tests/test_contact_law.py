"""The contact law itself (dembox/engine/contact_law.py), independent of whole runs:
the normal law's loading and unloading branches against hand-computed forces, the
tangential law against a hand-rolled reference (stick, slip, a rotating contact frame),
the elastic energies against the integral of the force, and the dissipation of a
loading/unloading cycle and of steady sliding against their closed forms.

The compiled kernels are called (not their Python source): that is what a step runs.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

from dembox.engine.contact_law import (E_ADDED_HANDOVER_BB, E_ADDED_HANDOVER_BS, E_DISS_FRICTION_BB,
                                       E_DISS_FRICTION_BS, E_DISS_NORMAL_BB, E_DISS_NORMAL_BS, N_ENERGY_ACC,
                                       energy_slot, normal_dissipation, normal_elastic_energy, normal_force,
                                       opening_energy, takeover_force, tangent_plane_force, tangential_elastic_energy,
                                       tangential_force)

KN = 1.0e5      # N/m, Table 1
EN2 = 0.13      # brick/brick
KT = 0.27 * KN
MU = 0.86
REL = 1e-12     # rounding of a few operations on values of order one, with margin


def test_loading_branch_adds_kn_times_the_overlap_increment():
    assert normal_force(0.0, 0.0, 1.0e-4, KN, EN2) == pytest.approx(KN * 1.0e-4, rel=REL)
    # from any point of the history, loading adds kn dh (not kn h: the force is incremental)
    fn = normal_force(3.0, 2.0e-4, 2.5e-4, KN, EN2)
    assert fn == pytest.approx(3.0 + KN * 0.5e-4, rel=REL)


def test_unloading_branch_is_the_line_through_the_origin_of_slope_en2_kn():
    # loaded to h1 = 1e-3 (fn = 100 N), then the overlap shrinks to 0.6e-3
    fn1 = normal_force(0.0, 0.0, 1.0e-3, KN, EN2)
    fn2 = normal_force(fn1, 1.0e-3, 0.6e-3, KN, EN2)
    assert fn2 == pytest.approx(EN2 * KN * 0.6e-3, rel=REL)
    # reloading from the unloading line: back up with slope kn from where it was
    fn3 = normal_force(fn2, 0.6e-3, 0.8e-3, KN, EN2)
    assert fn3 == pytest.approx(EN2 * KN * 0.6e-3 + KN * 0.2e-3, rel=REL)
    # equal overlaps count as loading (no jump onto the unloading line)
    assert normal_force(fn1, 1.0e-3, 1.0e-3, KN, EN2) == fn1
    # a take-over starts on the unloading line ([simulation] handover = "unloading"), or
    # from zero force ("loading")
    assert takeover_force(0.7e-3, KN, EN2, False) == pytest.approx(EN2 * KN * 0.7e-3, rel=REL)
    assert takeover_force(0.7e-3, KN, EN2, True) == 0.0


def test_normal_elastic_energy_is_the_integral_of_the_unloading_force():
    h = 1.3e-3
    integral, err = quad(lambda x: normal_force(KN * h, h, x, KN, EN2), 0.0, h)
    assert err < 1e-12
    assert normal_elastic_energy(h, KN, EN2) == pytest.approx(integral, rel=1e-10)


def test_a_loading_unloading_cycle_dissipates_the_hysteresis_area():
    """Load 0 -> h_max and unload back to 0 in n steps each: the dissipation summed
    over the steps is the area between the loading and the unloading lines,
    (1 - en2) kn h_max^2 / 2, but for the one step where the force drops from the
    loading to the unloading line, whose trapezoid misses at most
    (1 - en2) kn h_max dh / 2 (dh the step of the overlap)."""
    h_max, n = 1.0e-3, 400
    dh = h_max / n
    path = np.concatenate([np.linspace(0.0, h_max, n + 1), np.linspace(h_max, 0.0, n + 1)[1:]])
    fn, h_old, dissipated = 0.0, 0.0, 0.0
    for h in path[1:]:
        fn_new = normal_force(fn, h_old, h, KN, EN2)
        dissipated += normal_dissipation(fn, h_old, fn_new, h, KN, EN2)
        fn, h_old = fn_new, h
    area = (1.0 - EN2) * KN * h_max ** 2 / 2.0
    assert abs(dissipated - area) <= (1.0 - EN2) * KN * h_max * dh / 2.0 * (1.0 + 1e-9)
    assert abs(dissipated - area) > 0.0        # (the bound is not vacuous: the drop step is off)
    # with en2 = 1 the law is elastic: nothing is dissipated, to rounding
    fn, h_old, dissipated = 0.0, 0.0, 0.0
    for h in path[1:]:
        fn_new = normal_force(fn, h_old, h, KN, 1.0)
        dissipated += normal_dissipation(fn, h_old, fn_new, h, KN, 1.0)
        fn, h_old = fn_new, h
    assert abs(dissipated) < 1e-12 * KN * h_max ** 2


def _reference_tangential(t, n, v, dt, kt, mu, fn):
    """A hand-rolled incremental Coulomb law: the stored force turned into the tangent
    plane of n with its magnitude kept, minus kt times the tangential displacement,
    capped at mu fn."""
    t = np.asarray(t, float)
    n = np.asarray(n, float)
    mag = np.linalg.norm(t)
    proj = t - np.dot(t, n) * n
    if mag > 0 and np.linalg.norm(proj) > 0:
        t = proj * mag / np.linalg.norm(proj)
    d = (np.asarray(v) - np.dot(v, n) * n) * dt
    f = t - kt * d
    cap = mu * fn
    if np.linalg.norm(f) > cap:
        f *= cap / np.linalg.norm(f)
    return f, d


def test_stick_phase_stores_kt_times_the_sliding_and_dissipates_nothing():
    n = (0.0, 1.0, 0.0)
    v = (0.02, 0.3, -0.01)                  # m/s; the normal part (0.3) is no sliding
    dt, fn = 1.0e-5, 50.0
    f = np.zeros(3)
    dissipated = 0.0
    for step in range(200):
        ref, _ = _reference_tangential(f, n, v, dt, KT, MU, fn)
        fx, fy, fz, d = tangential_force(f[0], f[1], f[2], *n, *v, dt, KT, MU, fn, 0.0)
        f = np.array([fx, fy, fz])
        np.testing.assert_allclose(f, ref, rtol=1e-12, atol=1e-15)
        dissipated += d
    # 200 steps of sliding (0.02, 0, -0.01) m/s: f = -kt x displacement, below mu fn
    displacement = 200 * dt * np.array([0.02, 0.0, -0.01])
    np.testing.assert_allclose(f, -KT * displacement, rtol=1e-10)
    assert np.linalg.norm(f) < MU * fn
    # all the work went into the elastic energy: nothing dissipated, to rounding
    assert abs(dissipated) < 1e-9 * tangential_elastic_energy(*f, KT)


def test_tangential_elastic_energy_is_the_integral_of_the_force_over_the_sliding():
    """In a stick phase f = -kt s (s the sliding): the work done on the contact,
    integral of -f . ds, is |f|^2 / (2 kt)."""
    direction = np.array([0.6, 0.0, 0.8])
    s_max = 2.0e-4
    work, _ = quad(lambda s: KT * s, 0.0, s_max)
    f = -KT * s_max * direction
    assert tangential_elastic_energy(*f, KT) == pytest.approx(work, rel=1e-10)


def test_slip_phase_caps_the_force_at_mu_fn_and_dissipates_the_slip_work():
    """Sliding at constant velocity: once at the cap the force is mu fn against the
    sliding, its elastic energy constant, and each step dissipates mu fn |v| dt."""
    n = (0.0, 0.0, 1.0)
    v = np.array([0.5, -0.2, 0.0])
    dt, fn = 1.0e-5, 10.0
    speed = np.linalg.norm(v)
    f = np.zeros(3)
    stick_steps = int(MU * fn / (KT * speed * dt))      # steps before the cap is reached
    for _ in range(stick_steps + 2):
        fx, fy, fz, _ = tangential_force(*f, *n, *v, dt, KT, MU, fn, 0.0)
        f = np.array([fx, fy, fz])
    np.testing.assert_allclose(f, -MU * fn * v / speed, rtol=1e-12)
    dissipated = 0.0
    for _ in range(100):
        ref, _ = _reference_tangential(f, n, v, dt, KT, MU, fn)
        fx, fy, fz, d = tangential_force(*f, *n, *v, dt, KT, MU, fn, 0.0)
        f = np.array([fx, fy, fz])
        np.testing.assert_allclose(f, ref, rtol=1e-12)
        dissipated += d
    assert dissipated == pytest.approx(100 * MU * fn * speed * dt, rel=1e-9)


def test_a_rotating_contact_frame_turns_the_stored_force_with_its_magnitude_kept():
    t = np.array([3.0, 0.0, 4.0])          # N, in the plane of n0 = y
    for angle in (1e-6, 0.1, 0.7, 1.3):
        # the normal turned by `angle` about z: the stored force is projected onto the new
        # tangent plane and scaled back to |t| = 5
        n = np.array([-math.sin(angle), math.cos(angle), 0.0])
        tx, ty, tz, old2 = tangent_plane_force(*t, *n)
        out = np.array([tx, ty, tz])
        assert old2 == pytest.approx(25.0, rel=REL)
        assert np.linalg.norm(out) == pytest.approx(5.0, rel=1e-12)
        assert abs(np.dot(out, n)) < 1e-12 * 5.0
        proj = t - np.dot(t, n) * n
        np.testing.assert_allclose(out, proj * 5.0 / np.linalg.norm(proj), rtol=1e-12, atol=1e-14)
    # with the same normal and no sliding the force is unchanged, and nothing is dissipated
    fx, fy, fz, d = tangential_force(*t, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1e-5, KT, MU, 100.0, 0.0)
    assert (fx, fy, fz) == (3.0, 0.0, 4.0) and d == 0.0


def test_no_tangential_law_without_kt_or_mu():
    assert tangential_force(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 1e-5, 0.0, MU, 10.0, 0.0) == (0.0, 0.0, 0.0, 0.0)
    assert tangential_force(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 1e-5, KT, 0.0, 10.0, 0.0) == (0.0, 0.0, 0.0, 0.0)


def test_an_opening_contact_gives_up_exactly_its_elastic_energies():
    h, f = 4.0e-4, (1.0, -2.0, 0.5)
    normal, tangential = opening_energy(h, *f, KN, EN2, KT)
    assert normal == normal_elastic_energy(h, KN, EN2)
    assert tangential == tangential_elastic_energy(*f, KT)
    assert opening_energy(h, *f, KN, EN2, 0.0)[1] == 0.0


def test_energy_slots_are_distinct_and_body_support_follows_body_body():
    slots = {E_DISS_NORMAL_BB, E_DISS_NORMAL_BS, E_DISS_FRICTION_BB, E_DISS_FRICTION_BS, E_ADDED_HANDOVER_BB,
             E_ADDED_HANDOVER_BS}
    assert slots == set(range(N_ENERGY_ACC))
    for bb, bs in ((E_DISS_NORMAL_BB, E_DISS_NORMAL_BS), (E_DISS_FRICTION_BB, E_DISS_FRICTION_BS),
                   (E_ADDED_HANDOVER_BB, E_ADDED_HANDOVER_BS)):
        assert energy_slot(bb, False) == bb and energy_slot(bb, True) == bs
