"""Friction against theory (issue 19, item 2): a sphere hitting a plate obliquely in full
sliding gets the tangential impulse mu J and the spin 5 mu J / (2 m r); a sphere rolling
without slipping keeps rolling."""
from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import add_pair, base_scenario, floor, scenario
from dembox.engine.simulation import Simulation
from dembox.model import build_model

R_SPHERE = 0.01
MU = 0.3


def sphere_doc(position, velocity, angular_velocity=(0.0, 0.0, 0.0), gravity=(0.0, 0.0, 0.0), kn=1.0e7,
               en2=0.53, mu=MU):
    doc = base_scenario(gravity=list(gravity))
    doc["shapes"] = {"ball": {"type": "sphere", "radius": R_SPHERE}}
    add_pair(doc, "brick", "forex", dict(kn=kn, en2=en2, kt_kn=0.4, mu=mu))
    floor(doc)                                         # surface y = 0.001 (core at 0, radius 1 mm)
    doc["bodies"] = [{"shape": "ball", "material": "brick", "position": list(position),
                      "velocity": list(velocity), "angular_velocity": list(angular_velocity)}]
    return doc


def run_until_apart(model, max_steps=20000):
    sim = Simulation(model)
    sim.initialise()
    touched = False
    for _ in range(max_steps):
        sim.advance(1)
        n = sim.n_contacts
        touched |= n > 0
        if touched and n == 0:
            return sim
    raise AssertionError("the impact did not end")


def test_oblique_sliding_impact_gives_mu_J_and_the_spin_of_theory():
    """No gravity; 1 m/s normal, 3 m/s tangential: the contact point slides throughout (the
    slip velocity falls by 3.5 mu (1 + e) vn = 1.8 m/s < 3 m/s), so the tangential impulse
    is mu times the normal one and the spin 5 mu J / (2 m r), r the lever arm.  kn = 1e7 N/m
    keeps the overlap (at most vn sqrt(m / kn) = 27 um) under 0.3 % of r, the lever arm's
    error; 1 % is the tolerance."""
    vn, vt = 1.0, 3.0
    model = build_model(scenario(sphere_doc((0.0, 0.001 + R_SPHERE + 2e-4, 0.0), (vt, -vn, 0.0))))
    m = float(model.geometry.mass[0])
    sim = run_until_apart(model)
    v = sim.state.vel[0]
    w = sim.state.angvel[0]
    J = m * (v[1] + vn)                       # normal impulse (up)
    Jt = m * (vt - v[0])                      # tangential impulse (against the slip, -x)
    assert Jt / J == pytest.approx(MU, rel=0.01)
    # the friction at the bottom, -x, turns the ball about -z: omega_z = -r Jt / I
    I = 0.4 * m * R_SPHERE ** 2
    assert -w[2] == pytest.approx(5.0 * MU * J / (2.0 * m * R_SPHERE), rel=0.01)
    assert -w[2] == pytest.approx(R_SPHERE * Jt / I, rel=0.01)
    assert abs(w[0]) < 1e-9 and abs(w[1]) < 1e-9 and abs(v[2]) < 1e-12
    # and the normal restitution is the law's to the discretisation error of this dt (3.3 %
    # here: docs/accuracy.md; issue 19, item 1, is to bring it under 0.5 %)
    assert (v[1] / vn) ** 2 == pytest.approx(0.53, rel=0.05)


def test_a_sphere_rolling_without_slipping_keeps_rolling():
    """Under gravity, on a level plate, at v = omega r: no slip, so no friction work and no
    deceleration; after 0.2 s (8 cm rolled) the speed is kept within 1e-4 and the energy
    within 1e-5 of the kinetic energy (the contact's tangential spring only stores what the
    lever arm's shortening by the static overlap (m g / kn = 7 nm) makes it)."""
    v0 = 0.4
    r = R_SPHERE
    h_static = 1700.0 * 4.0 / 3.0 * math.pi * r ** 3 * 9.81 / 1.0e7
    y0 = 0.001 + r - h_static                             # resting on the plate
    model = build_model(scenario(sphere_doc((0.0, y0, 0.0), (v0, 0.0, 0.0), (0.0, 0.0, -v0 / r),
                                            gravity=(0.0, -9.81, 0.0))))
    sim = Simulation(model)
    sim.initialise()
    e0 = sim.energies()
    steps = int(round(0.2 / model.time_step.dt))
    sim.advance(steps)
    v = sim.state.vel[0]
    assert v[0] == pytest.approx(v0, rel=1e-4)
    assert abs(sim.state.angvel[0][2] * r + v[0]) < 1e-4 * v0
    e1 = sim.energies()
    friction = e1["dissipated_friction_body_support"] - e0["dissipated_friction_body_support"]
    assert abs(friction) < 1e-5 * e0["kinetic"]
    assert e1["kinetic"] == pytest.approx(e0["kinetic"], rel=1e-4)



def test_the_stored_tangential_force_turns_with_the_spin_about_the_normal():
    """contact_law.tangential_force: with no relative displacement, the stored force keeps its
    magnitude and turns by the pair's spin about the normal (objectivity), and the tilt of
    the normal alone turns it into the new plane with its magnitude kept."""
    from dembox.engine.contact_law import tangential_force
    f = tangential_force.py_func
    angle = 5e-3
    fx, fy, fz, diss = f(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1e-4, 1e4, 0.5, 10.0, angle)
    assert math.hypot(fx, fy) == pytest.approx(1.0, rel=1e-14) and fz == 0.0
    assert math.atan2(fy, fx) == pytest.approx(angle, rel=1e-12)
    assert abs(diss) < 1e-15                                  # turning stores and costs nothing
    n = np.array([math.sin(1e-3), 0.0, math.cos(1e-3)])       # the normal tilted about y
    fx, fy, fz, _ = f(1.0, 0.0, 0.0, n[0], n[1], n[2], 0.0, 0.0, 0.0, 1e-4, 1e4, 0.5, 10.0, 0.0)
    assert math.sqrt(fx * fx + fy * fy + fz * fz) == pytest.approx(1.0, rel=1e-14)
    assert abs(fx * n[0] + fy * n[1] + fz * n[2]) < 1e-15


def test_a_pair_spinning_rigidly_about_its_contact_normal_turns_its_force_with_it():
    """Two heavy spheres touching along x, spinning together about x (no motion of the contact
    point), a tangential force stored in the contact: after 0.02 s it keeps its magnitude and
    has turned with the pair by w t, as the bodies have."""
    doc = base_scenario(gravity=[0.0, 0.0, 0.0])
    doc["materials"]["lead"] = {"density": 1.0e15}           # the stored force moves nothing
    doc["shapes"] = {"ball": {"type": "sphere", "radius": R_SPHERE}}
    add_pair(doc, "lead", "lead", dict(kn=1.0e5, en2=1.0, kt_kn=0.4, mu=0.5))
    w = 20.0
    h = 1e-5                                                 # a small overlap: a normal force
    doc["bodies"] = [{"shape": "ball", "material": "lead", "position": [-(R_SPHERE - h / 2), 0.0, 0.0],
                      "angular_velocity": [w, 0.0, 0.0]},
                     {"shape": "ball", "material": "lead", "position": [R_SPHERE - h / 2, 0.0, 0.0],
                      "angular_velocity": [w, 0.0, 0.0]}]
    model = build_model(scenario(doc), allow_unstable_dt=True)
    sim = Simulation(model)
    sim.initialise()
    c = sim.contacts_
    g = int(np.flatnonzero(c.kind != 0)[0])
    assert abs(abs(c.normal[g, 0]) - 1.0) < 1e-12
    c.ft[g] = [0.0, 0.1, 0.0]                                # 0.1 N along y, within mu fn = 0.5 N
    steps = int(round(0.02 / model.time_step.dt))
    sim.advance(steps)
    t = steps * model.time_step.dt
    ft = sim.contacts_.ft[int(np.flatnonzero(sim.contacts_.kind != 0)[0])]
    assert math.hypot(ft[1], ft[2]) == pytest.approx(0.1, rel=1e-6)
    assert abs(ft[0]) < 1e-9
    assert math.atan2(ft[2], ft[1]) == pytest.approx(w * t, rel=1e-6)
