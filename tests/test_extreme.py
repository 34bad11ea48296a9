"""Extreme cases: violent and stiff impacts, slender blocks, bodies overlapping at the
start, a tall column and stacks at rest, a body leaving the domain.

Each test asserts physics (analytic results, conservation, bounds) with the tolerance
justified where it is set; the long versions are in scripts/extreme_cases.py
(docs/physics.md: "Deep contacts", "Overlaps at the start", "Bodies leaving the domain").
"""
from __future__ import annotations

import io
import math
import time

import numpy as np
import pytest
from click.testing import CliRunner

from conftest import BRICK_BRICK, BRICK_SUPPORT, add_pair, base_scenario, floor, scenario, write_scenario
from dembox.cli import main
from dembox.engine import broad_phase
from dembox.engine.simulation import EngineError, Simulation
from dembox.model import build_model
from dembox.run import RunError, run_scenario
from dembox.store import read_run

G = 9.81
R_SUM = 0.002          # brick radius 1 mm + forex plate (or other brick) radius 1 mm


def simulation(doc) -> Simulation:
    sim = Simulation(build_model(scenario(doc)))
    sim.initialise()
    return sim


def mechanical(sim) -> float:
    e = sim.energies()
    return e["kinetic"] + e["potential"] + e["elastic"]


def random_quat(rng) -> list:
    q = rng.normal(size=4)
    return (q / np.linalg.norm(q)).tolist()


def brick_on_plate(position, velocity, orientation=None, law=BRICK_SUPPORT, **simulation_keys):
    doc = base_scenario(duration=1.0, **simulation_keys)
    body = {"shape": "brick", "material": "brick", "position": list(position), "velocity": list(velocity)}
    if orientation is None:
        body["orientation_deg"] = [90.0, 0.0, 0.0]      # lying flat: the 8 mm side vertical
    else:
        body["orientation"] = orientation
    doc["bodies"] = [body]
    add_pair(doc, "brick", "forex", law)
    floor(doc)
    return doc


def touching_height(q) -> float:
    """Height of the centre of a brick of orientation q whose rounded surface touches the
    plate's (both radii 1 mm)."""
    sim = Simulation(build_model(scenario(brick_on_plate([0.0, 1.0, 0.0], [0.0, 0.0, 0.0], q))))
    from dembox.engine import loop
    loop.update_world_geometry(sim.model.geometry, sim.state, 0, sim.model.nbody)
    nv = sim.model.geometry.vert_start[1]
    return 1.0 - float(sim.state.world_vertices[:nv, 1].min()) + R_SUM


def impact(sim, max_steps=200000):
    """Step through the first contact of body 0: (v_in, v_out, largest overlap, highest
    mechanical energy seen minus the initial one, lowest core vertex height)."""
    mech0 = mechanical(sim)
    touched, v_in, h_max, gain, lowest = False, None, 0.0, -math.inf, math.inf
    nv = sim.model.geometry.vert_start[1]
    for _ in range(max_steps):
        v_prev = sim.state.vel[0].copy()
        sim.advance(1)
        gain = max(gain, mechanical(sim) - mech0)
        lowest = min(lowest, float(sim.state.world_vertices[:nv, 1].min()))
        if sim.n_contacts:
            if not touched:
                touched, v_in = True, v_prev
            h_max = max(h_max, float(sim.contacts()["overlap"].max()))
        elif touched:
            return v_in, sim.state.vel[0].copy(), h_max, gain, lowest
    raise AssertionError("the contact did not end")


# 1 ------------------------------------------------------------- impacts at 30 m/s
def test_flat_brick_at_30_m_s_rebounds_with_en2_without_tunnelling():
    """A 6.2 g brick flat on forex at 30 m/s: the peak overlap v sqrt(m / 4 kn) = 3.7 mm is
    nearly twice r_i + r_j, so the cores interpenetrate (deep contacts, docs/physics.md).
    The four corners stay in contact with the plate's upper face through its mid-plane,
    so the law is the same bilinear spring: (v_out / v_in)^2 = en2 within 2 % (~30 steps
    per contact at dt = "auto": O(dt) reversal error of 1-2 %, docs/physics.md; gravity's
    work during the 0.4 ms contact is 1e-5 of the energy).  Before: the brick went through
    the plate (at y = -1.4 m after 50 ms)."""
    sim = simulation(brick_on_plate([0.0, 0.0055, 0.0], [0.0, -30.0, 0.0]))
    v_in, v_out, h_max, gain, lowest = impact(sim)
    assert h_max > 1.5 * R_SUM                      # deep: the cores did interpenetrate
    assert lowest < 0.0                             # the core went below the plate's mid-plane
    assert v_out[1] > 0.0 and sim.state.pos[0, 1] > 0.004
    assert (v_out @ v_out) / (v_in @ v_in) == pytest.approx(0.53, rel=0.02)
    # no energy created at any step (the hysteresis removes 47 % of what is stored, far
    # more than the O((w dt)^2) energy error of the scheme; rounding allowed)
    assert gain <= 1e-12 * 0.5 * sim.model.geometry.mass[0] * 30.0 ** 2
    assert np.linalg.norm(sim.state.angvel[0]) < 1e-6        # symmetric: no spin
    assert abs(v_out[0]) < 1e-9 and abs(v_out[2]) < 1e-9


def test_tilted_bricks_at_30_m_s_rebound_without_tunnelling_or_energy_gain():
    """Random orientations at 30 m/s: corners and edges reach 5-6 mm of overlap (the
    cores 3-4 mm through the plate's mid-plane).  Each brick comes back above the plate,
    with no more mechanical energy than it had (translational + rotational + potential
    after the impact <= before; the bounce keeps 35-52 % of it) and the energy budget
    closes within 1 % of the impact energy (O(dt) integration error of the contact law,
    0.3 % measured)."""
    rng = np.random.default_rng(0)
    deepest = 0.0
    for _ in range(3):
        sim = simulation(brick_on_plate([0.0, 0.025, 0.0], [0.0, -30.0, 0.0], random_quat(rng)))
        e0 = sim.energies()
        mech0 = mechanical(sim)
        v_in, v_out, h_max, gain, lowest = impact(sim)
        sim.advance(200)                                     # 2.5 ms of flight
        nv = sim.model.geometry.vert_start[1]
        assert sim.state.vel[0, 1] > 0.0 and sim.state.world_vertices[:nv, 1].min() > R_SUM
        assert gain <= 1e-12 * mech0
        assert mechanical(sim) < 0.6 * mech0
        assert abs(sim.energies()["total"] - e0["total"]) < 0.01 * e0["kinetic"]
        deepest = max(deepest, h_max)
    assert deepest > 2.0 * R_SUM


def test_bricks_colliding_at_30_m_s_conserve_momentum_and_do_not_pass_through():
    """Brick against brick at 30 m/s, no gravity: overlaps up to 2 r_sum.  Momentum is
    exact to rounding (equal and opposite forces), the kinetic energy after lies between
    the perfectly plastic limit (1/2 of it for equal masses, translation only) and its
    initial value, and the bricks separate on the side they came from."""
    rng = np.random.default_rng(1)
    deepest = 0.0
    for _ in range(3):
        doc = base_scenario(gravity=[0.0, 0.0, 0.0], duration=0.01)
        doc["bodies"] = [
            {"shape": "brick", "material": "brick", "position": [-0.04, 0.0, 0.0],
             "orientation": random_quat(rng), "velocity": [30.0, 0.0, 0.0]},
            {"shape": "brick", "material": "brick", "position": [0.0, float(rng.uniform(-0.005, 0.005)), 0.0],
             "orientation": random_quat(rng)}]
        add_pair(doc, "brick", "brick", BRICK_BRICK)
        sim = simulation(doc)
        m = sim.model.geometry.mass[:2, None]
        p0 = np.sum(m * sim.state.vel[:2], axis=0)
        ke0 = sim.energies()["kinetic"]
        touched, worst = False, 0.0
        for _ in range(600):
            sim.advance(2)
            worst = max(worst, mechanical(sim) / ke0)
            if sim.n_contacts:
                touched = True
                deepest = max(deepest, float(sim.contacts()["overlap"].max()))
            elif touched:
                break
        assert touched and sim.n_contacts == 0
        p = np.sum(m * sim.state.vel[:2], axis=0)
        assert np.linalg.norm(p - p0) <= 1e-12 * np.linalg.norm(p0)
        assert worst <= 1.0 + 1e-12
        assert 0.5 <= sim.energies()["kinetic"] / ke0 <= 1.0
        assert sim.state.pos[1, 0] > sim.state.pos[0, 0]
    assert deepest > 1.2 * R_SUM


def test_a_deep_impact_within_the_fast_bodys_lists_is_followed():
    """At 60 m/s (kn = 1e5: the law itself wants an overlap of about 15 mm) the corner
    goes 4.6 times r_sum behind the plate's face; the fast brick's skin (docs/physics.md,
    "Per-body skins") lists the plate that deep, so the contact is followed: the brick
    comes back up, with less energy than it came with (before per-body skins this run
    stopped: the lists reached only r_sum + 2 mm)."""
    rng = np.random.default_rng(0)
    doc = brick_on_plate([0.0, 0.025, 0.0], [0.0, -60.0, 0.0], random_quat(rng))
    doc["simulation"]["duration"] = 0.01
    sim = simulation(doc)
    ke0 = sim.energies()["kinetic"]
    deepest = 0.0
    for _ in range(int(0.01 / sim.dt) // 10):
        sim.advance(10)
        if sim.n_contacts:
            deepest = max(deepest, float(sim.contacts()["overlap"].max()))
    assert deepest > 3.0 * R_SUM
    assert sim.n_contacts == 0 and sim.state.vel[0, 1] > 10.0
    assert mechanical(sim) < ke0


def test_an_impact_too_violent_to_follow_stops_with_a_clear_error(tmp_path):
    """At 200 m/s the corner goes deeper than even the fast brick's candidate lists reach
    (r_sum + its skin, at most its own size, behind the plate's face): the run stops (exit
    status 3) saying so, instead of letting the brick through."""
    rng = np.random.default_rng(0)
    doc = brick_on_plate([0.0, 0.025, 0.0], [0.0, -200.0, 0.0], random_quat(rng))
    doc["simulation"]["duration"] = 0.01
    with pytest.raises(RunError) as err:
        run_scenario(scenario(doc), tmp_path / "violent.h5", quiet=True)
    assert err.value.exit_code == 3
    assert "deeper than the sum of the radii" in str(err.value) and "body0" in str(err.value)
    with read_run(tmp_path / "violent.h5") as run:
        assert run.status == "failed"


# 2 ------------------------------------------------------------------ kn = 1e9
def test_stiff_contact_at_auto_dt_is_stable_and_restitutes_en2():
    """kn = 1e9 N/m: dt = "auto" scales as 1/sqrt(kn) (100 x smaller than at 1e5), the
    contact is resolved by the same ~37 steps, so the flat rebound gives en2 within 2 %
    (as at 1e5, docs/physics.md); a tilted brick bouncing for 3 ms (24 000 steps)
    stays finite and never gains mechanical energy."""
    stiff = dict(BRICK_SUPPORT, kn=1.0e9)
    soft = build_model(scenario(brick_on_plate([0.0, 0.0051, 0.0], [0.0, -1.4, 0.0]))).time_step
    sim = simulation(brick_on_plate([0.0, 0.0051, 0.0], [0.0, -1.4, 0.0], law=stiff))
    assert sim.model.time_step.critical == pytest.approx(soft.critical / 100.0, rel=1e-12)
    assert 0.24 * sim.model.time_step.critical < sim.dt <= 0.25 * sim.model.time_step.critical
    v_in, v_out, h_max, gain, _ = impact(sim)
    assert h_max == pytest.approx(1.4 * math.sqrt(sim.model.geometry.mass[0] / 4.0e9), rel=0.05)
    assert (v_out @ v_out) / (v_in @ v_in) == pytest.approx(0.53, rel=0.02)
    assert gain <= 1e-12 * 0.5 * sim.model.geometry.mass[0] * 1.4 ** 2
    assert np.linalg.norm(sim.state.angvel[0]) < 1e-6

    q = random_quat(np.random.default_rng(2))
    sim = simulation(brick_on_plate([0.0, touching_height(q) + 1.0e-4, 0.0], [0.0, -1.4, 0.0], q, law=stiff))
    mech0 = mechanical(sim)
    worst = -math.inf
    for _ in range(40):
        sim.advance(600)                               # 70 us of fall, then 3 ms of bouncing
        worst = max(worst, mechanical(sim) - mech0)
        assert np.all(np.isfinite(sim.state.pos)) and np.all(np.isfinite(sim.state.vel))
    assert sim.energies()["dissipated"] > 0.1 * (0.5 * sim.model.geometry.mass[0] * 1.4 ** 2)   # it did bounce
    assert worst <= 1e-12 * mech0 + 1e-15


# 3 ------------------------------------------------------------ slender blocks
@pytest.mark.parametrize("name, size, duration", [
    ("plate", [0.040, 0.020, 0.001], 0.6),      # aspect 40:1 (thickness)
    ("needle", [0.040, 0.001, 0.001], 0.4),     # aspect 40:1 (length); dt = 9e-8 s (lever factor 2500)
])
def test_slender_blocks_fall_and_come_to_rest(name, size, duration):
    """Dropped tumbling from 2.5 cm onto forex (radius 0.2 mm): never through the plate
    (the core stays above the plate's core), no mechanical energy gained at any check,
    no NaN, and at rest lying on a largest face at the height of its half thickness plus
    both radii, less the static overlap (m g / 4 kn < 0.01 um)."""
    radius = 0.0002
    doc = base_scenario(duration=duration)
    doc["shapes"] = {name: {"type": "box", "size": size, "radius": radius}}
    doc["bodies"] = [{"shape": name, "material": "brick", "position": [0.0, 0.025, 0.0],
                      "orientation": random_quat(np.random.default_rng(2)), "angular_velocity": [3.0, -2.0, 5.0]}]
    add_pair(doc, "brick", "forex", BRICK_SUPPORT)
    floor(doc)
    sim = simulation(doc)
    mech0 = mechanical(sim)
    at_rest = 0.001 + radius + 0.5 * (min(size) - 2 * radius)       # plate radius + own radius + half core
    released = mech0 - sim.model.geometry.mass[0] * G * at_rest
    nv = sim.model.geometry.vert_start[1]
    steps = int(round(duration / sim.dt))
    worst, lowest = -math.inf, math.inf
    for _ in range(100):
        sim.advance(steps // 100)
        worst = max(worst, mechanical(sim) - mech0)
        lowest = min(lowest, float(sim.state.world_vertices[:nv, 1].min()))
    assert worst <= 1e-9 * released
    assert lowest > 0.0
    e = sim.energies()
    assert e["kinetic"] < 1e-6 * released                  # at rest
    assert sim.n_contacts == 4                             # on the four corners of a largest face
    core_thickness = min(size) - 2 * radius
    assert np.ptp(sim.state.world_vertices[:nv, 1]) == pytest.approx(core_thickness, abs=1e-9)   # lying flat
    assert sim.state.pos[0, 1] == pytest.approx(at_rest, abs=1e-6)


# 4 ------------------------------------------------------- overlaps at the start
def test_cores_overlapping_at_the_start_are_refused_with_status_2_and_no_file(tmp_path):
    """A brick placed with its core through the plate, and two bricks whose cores
    intersect: refused before any step (exit status 2, no run file), naming the bodies
    and the depth.  Before: the first brick went through the plate."""
    doc = brick_on_plate([0.0, 0.002, 0.0], [0.0, 0.0, 0.0])       # core 1 mm below the plate's plane
    doc["bodies"][0]["name"] = "sunk"
    out = tmp_path / "sunk.h5"
    doc["output"]["file"] = str(out)
    r = CliRunner().invoke(main, ["run", write_scenario(doc, tmp_path / "sunk.toml"), "--quiet"])
    assert r.exit_code == 2, r.output
    assert "body 0 ('sunk') and support 1 ('floor'): cores interpenetrate by 0.001 m" in r.output
    assert not out.exists()
    r = CliRunner().invoke(main, ["check", str(tmp_path / "sunk.toml")])     # check finds it too
    assert r.exit_code == 2, r.output
    assert "body 0 ('sunk') and support 1 ('floor'): cores interpenetrate by 0.001 m" in r.output

    doc = base_scenario(gravity=[0.0, 0.0, 0.0])
    add_pair(doc, "brick", "brick", BRICK_BRICK)
    doc["bodies"] = [{"shape": "brick", "material": "brick", "name": n, "position": [x, 0.0, 0.0]}
                     for n, x in (("a", 0.0), ("b", 0.025))]       # 31 mm long, cores 29 mm: 4 mm into each other
    with pytest.raises(RunError) as err:
        run_scenario(scenario(doc), tmp_path / "ab.h5", quiet=True)
    assert err.value.exit_code == 2 and not (tmp_path / "ab.h5").exists()
    assert "body 0 ('a') and body 1 ('b'): cores interpenetrate by 0.004 m" in str(err.value)


def test_shallow_overlap_at_the_start_gives_back_its_elastic_energy(tmp_path):
    """A flat brick whose rounded shell overlaps the plate by h = 0.5 mm at each corner
    (cores 1.5 mm apart): accepted with a warning.  Its four contacts start loaded
    (fn = kn h, docs/physics.md) and unload along en2 kn h, so they give back the elastic
    energy counted at t = 0, 4 en2 kn h^2 / 2 = 0.0265 J: the brick rises to
    (that - m g h) / (m g) above its start, within 2 % (O(dt) error of the law's
    reversal).  No more, but for the one excess of the scheme: the first half-step kick
    uses the new contacts' loading-line force 4 kn h, not 4 en2 kn h, which adds
    dv = 4 (1 - en2) kn h dt / (2 m) to the velocity and m dv^2 / 2 (0.1 %) to the energy."""
    h0 = 0.0005
    doc = brick_on_plate([0.0, 0.005 - h0, 0.0], [0.0, 0.0, 0.0])
    doc["simulation"]["duration"] = 0.45
    doc["output"]["snapshot_every"] = 0.005
    stream = io.StringIO()
    run_scenario(scenario(doc), tmp_path / "preloaded.h5", quiet=True, stream=stream)
    assert "4 contact point(s) overlap at the start, the largest by 0.0005 m (25 %" in stream.getvalue()
    write_scenario(doc, tmp_path / "preloaded.toml")
    r = CliRunner().invoke(main, ["check", str(tmp_path / "preloaded.toml")])
    assert r.exit_code == 0, r.output
    assert "initial overlaps: 4 contact point(s) overlap at the start, the largest by 0.0005 m (25 %" in r.output
    r = CliRunner().invoke(main, ["info", str(tmp_path / "preloaded.h5")])
    assert "overlaps:    4 contact point(s) overlapping at the start, the largest by 0.0005 m" in r.output
    with read_run(tmp_path / "preloaded.h5") as run:
        e = run.series("energy")
        y = run.series("snapshots")["position"][:, 0, 1]
        assert run.attrs["initial_overlap_count"] == 4
    sim = simulation(doc)
    m = sim.model.geometry.mass[0]
    elastic0 = 4 * 0.5 * 0.53 * 1.0e5 * h0 ** 2
    assert sim.energies()["elastic"] == pytest.approx(elastic0, rel=1e-9)
    rise = (elastic0 - m * G * h0) / (m * G)
    assert y.max() - y[0] == pytest.approx(rise, rel=0.02)
    dv = 4 * (1 - 0.53) * 1.0e5 * h0 * sim.dt / (2 * m)
    assert y.max() - y[0] <= rise + 1.5 * (0.5 * m * dv ** 2) / (m * G)
    assert np.max(np.abs(e["total"] - e["total"][0])) < 0.01 * elastic0


# 5 ---------------------------------------------------------- a tall column
def _column(n, offset):
    doc = base_scenario(duration=2.0)
    add_pair(doc, "brick", "forex", BRICK_SUPPORT)
    add_pair(doc, "brick", "brick", BRICK_BRICK)
    floor(doc)
    rng = np.random.default_rng(4)
    for k in range(n):
        dx, dz = rng.uniform(-offset, offset, 2)
        doc["bodies"].append({"shape": "brick", "material": "brick",
                              "position": [float(dx), 0.005 + 0.008 * k - 1e-7 * (k + 1), float(dz)],
                              "orientation_deg": [90.0, 0.0, 0.0]})
    return doc


def _stands_still(sim, settle, window):
    """Settle, then watch: (largest displacement of the top brick, largest rise of the
    mechanical energy above its settled value, kinetic energy at the end)."""
    sim.advance(int(round(settle / sim.dt)))
    top = sim.state.pos[sim.model.nfree - 1].copy()
    mech1 = mechanical(sim)
    steps = int(round(window / sim.dt)) // 20
    moved, gain = 0.0, -math.inf
    for _ in range(20):
        sim.advance(steps)
        moved = max(moved, float(np.linalg.norm(sim.state.pos[sim.model.nfree - 1] - top)))
        gain = max(gain, mechanical(sim) - mech1)
    return moved, gain, sim.energies()["kinetic"]


def column_elastic(sim) -> float:
    """The elastic scale of a column: its compression under its own weight on the loading
    line, the sum over the interfaces of (bricks above) m g / (4 kn): 29 um for 20 bricks."""
    n = sim.model.nfree
    return n * (n - 1) / 2 * sim.model.geometry.mass[0] * G / (4 * BRICK_BRICK["kn"])


def test_column_of_20_bricks_stands_still():
    """20 bricks stacked flat (random offsets of up to 0.1 mm, so that no two corners
    coincide), placed touching: after 0.3 s of settling the top brick moves, over 1 s,
    less than the column's elastic compression under its own weight (29 um): what is
    left of the settling is a rocking of the column (period 0.37 s, 24 um at the top,
    decaying: 16 um after 5 s), a creep would drift without bound.  The mechanical
    energy never rises (rounding of the 0.1 J potential energy allowed).  The full 5 s
    case: scripts/extreme_cases.py."""
    sim = simulation(_column(20, 1.0e-4))
    moved, gain, ke = _stands_still(sim, 0.3, 1.0)
    assert moved < column_elastic(sim), moved
    assert gain <= 1e-12, gain
    assert ke < 1e-8                     # 1e-6 of m g x brick thickness per brick


@pytest.mark.xfail(strict=True, reason="known limitation (docs/physics.md, 'Hand-overs'): with corners "
                   "exactly on corners, the corner contact hops between the two vertices' groups and the "
                   "decomposition counts it twice for part of the time: the column sways by 54 um at the top, "
                   "twice its elastic compression (it no longer gains energy: the hops are booked as hand-overs)")
def test_exactly_aligned_column_stands_still():
    sim = simulation(_column(20, 0.0))
    moved, gain, ke = _stands_still(sim, 0.3, 0.6)
    assert moved < column_elastic(sim) and gain <= 1e-12


# 6 --------------------------------------------------------- stacks at rest
def crossed_stacks(towers_x, towers_z, layers, rng, jitter=1.0e-4, yaw_deg=0.3):
    """Towers of crossed pairs of bricks (2 per layer, each layer turned 90 degrees), on a
    40 mm grid, with small random offsets and yaws; 2 x towers_x x towers_z x layers bricks."""
    bodies = []
    for a in range(towers_x):
        for b in range(towers_z):
            cx, cz = a * 0.040, b * 0.040
            for layer in range(layers):
                y = 0.005 + 0.008 * layer - 1e-7 * (layer + 1)
                for side in (-1.0, 1.0):
                    jx, jz = rng.uniform(-jitter, jitter, 2)
                    yaw = float(rng.uniform(-yaw_deg, yaw_deg))
                    if layer % 2 == 0:      # long axis along x, the pair side by side along z
                        p, o = [cx + jx, y, cz + side * 0.00775 + jz], [90.0, yaw, 0.0]
                    else:                   # long axis along z
                        p, o = [cx + side * 0.00775 + jx, y, cz + jz], [90.0, 90.0 + yaw, 0.0]
                    bodies.append({"shape": "brick", "material": "brick", "position": [float(x) for x in p],
                                   "orientation_deg": o})
    return bodies


def test_60_bricks_in_crossed_stacks_stay_at_rest():
    """Six towers of five crossed layers: after 0.1 s of settling, 0.4 s at rest: no brick
    moves by more than 1 um (the static overlaps are 0.1-1 um; measured: 1e-9 m), none
    turns by more than 1e-6 rad, the mechanical energy never rises.  1000 bricks for 10 s:
    scripts/extreme_cases.py."""
    doc = base_scenario(duration=1.0)
    add_pair(doc, "brick", "forex", BRICK_SUPPORT)
    add_pair(doc, "brick", "brick", BRICK_BRICK)
    floor(doc)
    doc["bodies"] = crossed_stacks(3, 2, 5, np.random.default_rng(4))
    sim = simulation(doc)
    n = sim.model.nfree
    assert n == 60
    sim.advance(int(round(0.1 / sim.dt)))
    p1, q1, mech1 = sim.state.pos[:n].copy(), sim.state.quat[:n].copy(), mechanical(sim)
    steps = int(round(0.4 / sim.dt)) // 10
    moved, turned, gain = 0.0, 0.0, -math.inf
    for _ in range(10):
        sim.advance(steps)
        moved = max(moved, float(np.max(np.linalg.norm(sim.state.pos[:n] - p1, axis=1))))
        turned = max(turned, float(np.max(np.abs(sim.state.quat[:n] - q1))) * 2.0)
        gain = max(gain, mechanical(sim) - mech1)
    assert moved < 1e-6, moved
    assert turned < 1e-6, turned
    assert gain <= 1e-12, gain
    assert sim.n_contacts > 4 * n                 # every brick rests on its neighbours
    assert sim.rebuilds == 1                      # nothing moved far enough to rebuild


# 7 -------------------------------------------------------- leaving the domain
def test_a_brick_falling_off_the_plate_is_reported_and_touches_nothing(tmp_path):
    """Three bricks rest on a 10 cm plate; a fourth slides off its edge at 1.5 m/s and
    falls.  Once below the plate by more than the margin (2 x reach + skin) it is taken
    out of the contact detection: the run reports it (notice, run-file attributes), its
    fall is exact free flight (velocity-Verlet under constant g), the others stay put and
    an until-rest stage ends at rest although the fallen brick keeps accelerating."""
    doc = base_scenario()
    doc["simulation"].pop("duration")
    add_pair(doc, "brick", "forex", BRICK_SUPPORT)
    add_pair(doc, "brick", "brick", BRICK_BRICK)
    floor(doc, size=0.1)
    doc["bodies"] = [{"shape": "brick", "material": "brick", "name": f"rest{k}",
                      "position": [-0.03, 0.005 - 1e-7, z], "orientation_deg": [90.0, 0.0, 0.0]}
                     for k, z in enumerate((-0.03, 0.0, 0.03))]
    doc["bodies"].append({"shape": "brick", "material": "brick", "name": "leaver",
                          "position": [0.03, 0.005 - 1e-7, 0.0], "orientation_deg": [90.0, 0.0, 0.0],
                          "velocity": [1.5, 0.0, 0.0]})
    doc["stages"] = [{"name": "watch", "until": "rest", "max_duration": 1.0, "rest_time": 0.05,
                      "rest_kinetic_energy": 1e-6}]
    stream = io.StringIO()
    run_scenario(scenario(doc), tmp_path / "leave.h5", quiet=True, stream=stream)
    text = stream.getvalue()
    assert "warning: left the domain: body 3 ('leaver') at t = " in text
    assert "1 of the 4 free bodies left the domain during the run" in text
    with read_run(tmp_path / "leave.h5") as run:
        assert run.attrs["bodies_left_domain"] == 1
        assert run.attrs["bodies_left_domain_names"] == "leaver"
        stage = run.series("stages")
        pos = run.series("snapshots")["position"]
        t = run.series("snapshots")["time"]
    r = CliRunner().invoke(main, ["info", str(tmp_path / "leave.h5")])
    assert "left domain: 1 free bodies, in free flight from then on: leaver" in r.output, r.output
    assert stage["reason"][0] == 1                            # rest, not max_duration
    assert stage["end_time"][0] < 0.5
    assert np.max(np.abs(pos[-1, :3] - pos[0, :3])) < 1e-6     # the others did not move
    # the leaver: free fall once far below the plate
    far = np.flatnonzero(pos[:, 3, 1] < -0.1)
    assert far.size >= 3
    k0 = far[0]
    dt_ = t[far] - t[k0]
    vy0 = (pos[k0 + 1, 3, 1] - pos[k0 - 1, 3, 1]) / (t[k0 + 1] - t[k0 - 1])   # exact for a parabola
    assert np.max(np.abs(pos[far, 3, 1] - (pos[k0, 3, 1] + vy0 * dt_ - 0.5 * G * dt_ ** 2))) < 1e-9
    vx = (pos[far[-1], 3, 0] - pos[k0, 3, 0]) / (t[far[-1]] - t[k0])
    assert np.max(np.abs(pos[far, 3, 0] - (pos[k0, 3, 0] + vx * dt_))) < 1e-9


def test_a_body_kilometres_away_costs_nothing():
    """A brick 1 km below the plate falling at 90 m/s (more than half the skin per step):
    taken out at the first rebuild, it triggers no rebuild and no 'moves more than half
    the skin' stop, and flies exactly (velocity-Verlet is exact for constant g).  The cell
    grid itself copes with bodies kilometres away (its keys wrap beyond +-41 km, which
    only adds false candidates that the distance test drops): the pairs of a heap are
    the same with two far bodies added, and computed as fast."""
    doc = add_pair(brick_on_plate([0.0, 0.005 - 1e-7, 0.0], [0.0, 0.0, 0.0]), "brick", "brick", BRICK_BRICK)
    doc["bodies"].append({"shape": "brick", "material": "brick", "name": "far", "position": [0.0, -1000.0, 0.0],
                          "velocity": [0.0, -90.0, 0.0]})
    sim = simulation(doc)
    assert list(sim.left_domain) == [1]
    rebuilds = sim.rebuilds
    sim.advance(2000)
    t = sim.time
    assert sim.rebuilds == rebuilds
    assert sim.state.pos[1, 1] == pytest.approx(-1000.0 - 90.0 * t - 0.5 * G * t * t, abs=1e-9)
    assert np.linalg.norm(sim.state.pos[0] - [0.0, 0.005, 0.0]) < 1e-5      # the other one rests

    from test_neighbors import _heap
    heap = _heap(np.random.default_rng(3), 40, 0.06)
    geo, st = heap.model.geometry, heap.state
    t0 = time.perf_counter()
    ref = broad_phase.body_pairs(geo, st.pos, st.world_vertices, st.world_normals, 0.004, heap.active, st.rot)
    t_ref = time.perf_counter() - t0
    st.pos[0] = [5000.0, -3000.0, 2000.0]
    st.pos[1] = [0.0, -1.0e9, 0.0]                 # beyond the key range: wraps
    t0 = time.perf_counter()
    got = broad_phase.body_pairs(geo, st.pos, st.world_vertices, st.world_normals, 0.004, heap.active, st.rot)
    t_far = time.perf_counter() - t0
    keep = [(i, j) for i, j in zip(*ref) if i > 1 and j > 1]
    assert list(zip(*got)) == keep
    assert t_far < 10.0 * t_ref + 0.01


def test_a_vertex_leaving_a_face_of_a_many_faced_polyhedron_opens(tmp_path):
    """A box's corner touching an icosahedral rock (faces 41 degrees apart) loads, unloads
    and opens: it is not carried onto the neighbouring face whose plane it is behind (which
    made an overlap of 0.114 m > r_i + r_j = 0.1 m and injected 1.9e5 J before the fix).
    The energy budget closes to 1e-3 of the energy that flowed, and no contact is ever
    deeper than r_i + r_j (tests/data/deep_vertex_reopen.toml)."""
    from pathlib import Path

    from dembox.engine.simulation import Simulation
    from dembox.model import build_model
    from dembox.scenario import load_scenario
    sc = load_scenario(Path(__file__).resolve().parent / "data" / "deep_vertex_reopen.toml")
    sim = Simulation(build_model(sc))
    sim.initialise()
    geo = sim.model.geometry
    touched = 0
    for _ in range(40):
        sim.advance(5)
        c = sim.contacts()
        touched += c["kind"].shape[0]
        assert np.all(c["overlap"] <= geo.radius[c["body_i"]] + geo.radius[c["body_j"]])
    assert touched > 0                      # they did collide
    e = sim.energies()
    e0 = sim.initial_energy
    assert abs(e["total"] - e0["total"]) < 1e-3 * e0["total"]
