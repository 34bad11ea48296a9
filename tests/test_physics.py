"""Physics of the core engine against analytic results and conservation laws.

Tolerances are the upper bounds the issue sets; each test says why the
numerical scheme should meet them.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import BRICK, BRICK_BRICK, BRICK_SUPPORT, add_pair, base_scenario, floor, scenario
from dembox.engine.simulation import Simulation
from dembox.model import build_model
from dembox.shapes import quat_from_euler_deg, quat_multiply, quat_to_matrix

G = 9.81


def simulation(doc) -> Simulation:
    sim = Simulation(build_model(scenario(doc)))
    sim.initialise()
    return sim


def angular_momentum(sim: Simulation) -> np.ndarray:
    n = sim.model.nfree
    m = sim.model.geometry.mass[:n, None]
    st = sim.state
    return np.sum(np.cross(st.pos[:n], m * st.vel[:n]) + st.angmom[:n], axis=0)


def spin_momentum(sim: Simulation, b: int = 0) -> np.ndarray:
    """I_world w recomputed from the orientation and angular velocity (not the stored L)."""
    R = quat_to_matrix(sim.state.quat[b])
    inertia = sim.model.geometry.inertia[b]
    return R @ (inertia * (R.T @ sim.state.angvel[b]))


def run_until_contact_ends(sim: Simulation, max_steps: int = 200000):
    """Step one step at a time through the first contact; returns (v_in, v_out, max overlap)."""
    touched, v_in, h_max = False, None, 0.0
    for _ in range(max_steps):
        v_prev = sim.state.vel[0].copy()
        sim.advance(1)
        n = sim.n_contacts
        if n:
            if not touched:
                touched, v_in = True, v_prev
            h_max = max(h_max, float(sim.contacts()["overlap"].max()))
        elif touched:
            return v_in, sim.state.vel[0].copy(), h_max
    raise AssertionError("the contact did not end")


# 1 ------------------------------------------------------------------ free flight
def test_free_flight_follows_the_parabola():
    """Velocity-Verlet integrates constant acceleration exactly: only rounding remains."""
    doc = base_scenario(dt=1.0e-4, duration=0.5)
    doc["bodies"] = [{"shape": "brick", "material": "brick", "position": [0.1, 1.0, -0.2],
                      "orientation_deg": [10, 20, 30], "velocity": [1.5, 2.0, -0.5],
                      "angular_velocity": [3.0, -7.0, 11.0]}]
    sim = simulation(doc)
    r0 = np.array([0.1, 1.0, -0.2])
    v0 = np.array([1.5, 2.0, -0.5])
    g = np.array([0.0, -G, 0.0])
    worst = 0.0
    for _ in range(50):
        sim.advance(100)
        t = sim.time
        expected = r0 + v0 * t + 0.5 * g * t * t
        worst = max(worst, float(np.max(np.abs(sim.state.pos[0] - expected))))
    assert sim.time == pytest.approx(0.5)
    assert worst < 1e-9


# 2 ------------------------------------------------------------ torque-free rotation
@pytest.mark.parametrize("omega_body", [
    [4.0, 9.0, 15.0],          # generic
    [0.02, 20.0, 0.02],        # near the intermediate axis: the body tumbles (Dzhanibekov)
])
def test_torque_free_rotation_conserves_energy_and_momentum(omega_body):
    """Second-order scheme: drift over 1 s at dt = 1e-5 ~ (w dt)^2 w t << 1e-4."""
    doc = base_scenario(dt=1.0e-5, duration=1.0, gravity=[0.0, 0.0, 0.0])
    q = quat_from_euler_deg(30.0, -15.0, 50.0)
    R = quat_to_matrix(q)
    doc["bodies"] = [{"shape": "brick", "material": "brick", "position": [0.0, 0.0, 0.0],
                      "orientation": [float(x) for x in q],
                      "angular_velocity": [float(x) for x in R @ np.array(omega_body)]}]
    sim = simulation(doc)

    def energy_and_momentum():
        L = spin_momentum(sim)
        return 0.5 * float(sim.state.angvel[0] @ L), L

    e0, L0 = energy_and_momentum()
    worst_e = worst_l = 0.0
    body_axis_y = []
    for _ in range(100):
        sim.advance(1000)
        e, L = energy_and_momentum()
        worst_e = max(worst_e, abs(e - e0) / e0)
        worst_l = max(worst_l, float(np.linalg.norm(L - L0) / np.linalg.norm(L0)))
        Rb = quat_to_matrix(sim.state.quat[0])
        body_axis_y.append(float((Rb.T @ sim.state.angvel[0])[1]))
    assert abs(np.linalg.norm(sim.state.quat[0]) - 1.0) < 1e-12
    assert worst_e < 1e-4
    assert worst_l < 1e-4
    if omega_body[1] == 20.0:
        # the intermediate-axis spin really flips (the test exercises the unstable case)
        assert min(body_axis_y) < -0.5 * 20.0


# 3 ---------------------------------------------------------------- sphere restitution
@pytest.mark.parametrize("kn", [1.0e4, 1.0e5, 1.0e7])
@pytest.mark.parametrize("en2", [0.13, 0.53, 1.0])
def test_sphere_normal_impact_restitutes_en2(en2, kn):
    """(v_out / v_in)^2 = en2 whatever kn: the bilinear law's defining property (Eq. 3).

    Without gravity the ratio is exactly en2 for the continuous law.  With
    gravity the weight works during the contact: the energy balance of the
    loading and unloading branches gives exactly
        (KE_out + m g h_max) / (KE_in + m g h_max) = en2,
    which is checked on a real drop.  The step resolves the contact with ~200
    steps (the discretisation error of the force reversal is O(dt), see
    docs/physics.md), which keeps the error well under 1 %.
    """
    for gravity in (0.0, -G):
        doc = base_scenario(gravity=[0.0, gravity, 0.0], dt_safety=0.02, duration=1.0)
        doc["shapes"] = {"ball": {"type": "sphere", "radius": 0.01}}
        height = 0.05 if gravity else 0.0
        v0 = 0.0 if gravity else -1.0
        doc["bodies"] = [{"shape": "ball", "material": "brick", "position": [0.0, 0.011 + height, 0.0],
                          "velocity": [0.0, v0, 0.0]}]
        add_pair(doc, "brick", "forex", dict(kn=kn, en2=en2, kt_kn=0.42, mu=0.46))
        floor(doc)
        sim = simulation(doc)
        v_in, v_out, h_max = run_until_contact_ends(sim)
        m = sim.model.geometry.mass[0]
        work = m * abs(gravity) * h_max
        ratio = (0.5 * m * v_out @ v_out + work) / (0.5 * m * v_in @ v_in + work)
        assert ratio == pytest.approx(en2, rel=0.01), (gravity, ratio)
        assert abs(v_out[0]) < 1e-9 and abs(v_out[2]) < 1e-9   # a normal impact stays normal


# 4 ------------------------------------------------------------------ flat brick drop
def test_flat_brick_rebounds_with_en2_and_no_spin():
    """Four corners touch together: the rebound energy ratio is en2; symmetry forbids spin.

    Dropped from 10 cm (impact 1.4 m/s) the weight's work during the 0.5 ms
    contact is ~0.2 % of the energy, inside the 2 % bound of the raw ratio."""
    doc = base_scenario(duration=0.3, dt_safety=0.1)
    doc["bodies"] = [{"shape": "brick", "material": "brick", "position": [0.0, 0.105, 0.0],
                      "orientation_deg": [90.0, 0.0, 0.0]}]   # 8 mm side along y: lying flat
    add_pair(doc, "brick", "forex", BRICK_SUPPORT)
    floor(doc)
    sim = simulation(doc)
    v_in, v_out, _ = run_until_contact_ends(sim)
    assert (v_out @ v_out) / (v_in @ v_in) == pytest.approx(0.53, rel=0.02)
    assert np.linalg.norm(sim.state.angvel[0]) < 1e-6
    assert abs(v_out[0]) < 1e-9 and abs(v_out[2]) < 1e-9


# 5 -------------------------------------------------------------------- incline
def _brick_on_incline(theta_deg: float, duration: float):
    theta = math.radians(theta_deg)
    down = np.array([math.cos(theta), -math.sin(theta), 0.0])     # down the slope
    normal = np.array([math.sin(theta), math.cos(theta), 0.0])   # out of the slope
    doc = base_scenario(duration=duration, dt=1.0e-5)
    doc["output"]["snapshot_every"] = 1.0e-3
    origin = -1.0 * down + np.array([0.0, 0.0, -0.5])
    doc["supports"] = [{"name": "slope", "type": "rectangle", "material": "forex",
                        "origin": [float(x) for x in origin], "u": [float(x) for x in 2.0 * down],
                        "v": [0.0, 0.0, 1.0], "radius": 0.001}]
    # lying flat on the slope: body z (8 mm) along the slope normal, body x along the slope
    q = quat_multiply(quat_from_euler_deg(0.0, 0.0, -theta_deg), quat_from_euler_deg(90.0, 0.0, 0.0))
    R = quat_to_matrix(q)
    assert np.allclose(R @ [0, 0, 1], [0, 0, 0] + (-normal if (R @ [0, 0, 1]) @ normal < 0 else normal))
    centre = (0.004 + 0.001 - 1.0e-7) * normal          # half thickness + plate radius, touching
    doc["bodies"] = [{"shape": "brick", "material": "brick", "position": [float(x) for x in centre],
                      "orientation": [float(x) for x in q]}]
    add_pair(doc, "brick", "forex", BRICK_SUPPORT)
    return simulation(doc), down


def test_brick_stays_put_on_a_20_degree_incline():
    """tan 20° = 0.36 < mu = 0.46: static friction holds the brick (no creep)."""
    sim, down = _brick_on_incline(20.0, 1.5)
    sim.advance(50000)                      # 0.5 s to settle
    start = sim.state.pos[0].copy()
    worst = 0.0
    for _ in range(100):
        sim.advance(1000)
        worst = max(worst, float(np.linalg.norm(sim.state.pos[0] - start)))
    assert worst < 1e-6


def test_brick_slides_down_a_45_degree_incline_at_coulomb_acceleration():
    """a = g (sin θ - mu cos θ) for a brick sliding flat: fit s(t) = s0 + v0 t + a t^2 / 2."""
    sim, down = _brick_on_incline(45.0, 0.4)
    sim.advance(5000)                       # let the contact establish
    times, s = [], []
    for _ in range(30):
        sim.advance(1000)
        times.append(sim.time)
        s.append(float(sim.state.pos[0] @ down))
    a = 2.0 * np.polyfit(times, s, 2)[0]
    theta = math.radians(45.0)
    expected = G * (math.sin(theta) - 0.46 * math.cos(theta))
    assert a == pytest.approx(expected, rel=0.01)


# 6 ------------------------------------------------------------------ resting brick
def test_brick_at_rest_has_no_jitter_and_carries_its_weight():
    """At rest the bilinear law settles where the loading and unloading lines meet;
    afterwards nothing moves and the normal forces carry m g exactly."""
    doc = base_scenario(duration=6.0, dt=1.0e-5)
    doc["bodies"] = [{"shape": "brick", "material": "brick", "position": [0.0, 0.005 - 1e-7, 0.0],
                      "orientation_deg": [90.0, 0.0, 0.0]}]
    add_pair(doc, "brick", "forex", BRICK_SUPPORT)
    floor(doc)
    sim = simulation(doc)
    sim.advance(100000)                     # 1 s to settle
    start = sim.state.pos[0].copy()
    q_start = sim.state.quat[0].copy()
    worst = 0.0
    for _ in range(50):                     # 5 s at rest
        sim.advance(10000)
        worst = max(worst, float(np.linalg.norm(sim.state.pos[0] - start)))
    m = sim.model.geometry.mass[0]
    c = sim.contacts()
    assert len(c["fn"]) == 4                # the four lower corners
    assert worst < 1e-9
    assert np.max(np.abs(sim.state.quat[0] - q_start)) < 1e-9
    assert np.linalg.norm(sim.state.vel[0]) < 1e-9
    assert np.sum(c["fn"] * c["normal"][:, 1]) == pytest.approx(m * G, rel=1e-6)


# 7 ------------------------------------------------------------- two bricks collide
def _two_bricks(law):
    doc = base_scenario(gravity=[0.0, 0.0, 0.0], dt=2.0e-6, duration=0.02)
    doc["bodies"] = [
        {"shape": "brick", "material": "brick", "position": [-0.03, 0.003, 0.002],
         "orientation_deg": [10.0, 20.0, 30.0], "velocity": [1.2, 0.0, 0.1],
         "angular_velocity": [5.0, -3.0, 8.0]},
        {"shape": "brick", "material": "brick", "position": [0.0, 0.0, 0.0],
         "orientation_deg": [-20.0, 40.0, 5.0], "velocity": [-0.3, 0.05, 0.0]},
    ]
    add_pair(doc, "brick", "brick", law)
    return simulation(doc)


def test_colliding_bricks_conserve_momentum():
    """Equal and opposite forces at a common point: linear and angular momentum exact to rounding."""
    sim = _two_bricks(BRICK_BRICK)
    m = sim.model.geometry.mass[:2, None]
    p0 = np.sum(m * sim.state.vel[:2], axis=0)
    L0 = angular_momentum(sim)
    touched = False
    for _ in range(100):
        sim.advance(100)
        touched |= sim.n_contacts > 0
    assert touched and sim.n_contacts == 0     # they met and separated
    p = np.sum(m * sim.state.vel[:2], axis=0)
    L = angular_momentum(sim)
    assert np.linalg.norm(p - p0) <= 1e-10 * np.linalg.norm(p0)
    assert np.linalg.norm(L - L0) <= 1e-10 * np.linalg.norm(L0)
    assert sim.energies()["dissipated"] > 0.0


def test_frictionless_elastic_collision_conserves_kinetic_energy():
    sim = _two_bricks(dict(kn=1.0e5, en2=1.0, kt_kn=0.0, mu=0.0))
    e0 = sim.energies()["kinetic"]
    touched = False
    for _ in range(100):
        sim.advance(100)
        touched |= sim.n_contacts > 0
    assert touched and sim.n_contacts == 0
    assert sim.energies()["kinetic"] == pytest.approx(e0, rel=0.005)


# 8 ------------------------------------------------------------------ energy budget
def test_energy_budget_closes_on_the_brick_drop(tmp_path):
    """E0 = kinetic + potential + elastic + dissipated at every snapshot, within 1 % of E0."""
    from dembox.run import run_scenario
    from dembox.scenario import load_scenario
    from dembox.store import read_run
    sc = load_scenario("scenarios/brick_drop.toml")
    run_scenario(sc, tmp_path / "drop.h5", quiet=True)
    with read_run(tmp_path / "drop.h5") as run:
        e = run.series("energy")
        counts = run.series("contacts")
    total = e["total"]
    e0 = total[0]
    assert np.max(np.abs(total - e0)) < 0.01 * e0
    assert counts["body_support"].max() > 0                  # it did bounce
    dissipated = e["dissipated_normal_body_support"][-1] + e["dissipated_friction_body_support"][-1]
    assert dissipated > 0.3 * e0                               # and lost energy doing so
    assert e["dissipated_normal_body_body"].max() == 0.0       # no body-body contact exists
