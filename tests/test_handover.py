"""Contact take-overs (docs/physics.md, "Take-overs"): a contact group that starts
touching at an overlap no approach within the step can have made (an edge crossing
entering its edges' interiors, a corner that another vertex's group was carrying)
starts on the unloading line, fn = en2 kn h, and its elastic energy is booked as
added by the model, so that the energy budget closes; genuine impacts are never
take-overs and still start on the loading line.
"""
from __future__ import annotations

import numpy as np
import pytest

from conftest import BRICK_BRICK, BRICK_SUPPORT, add_pair, base_scenario, floor, scenario
from dembox.engine.contact_law import N_ENERGY_ACC
from dembox.engine.detection import KIND_EDGE_EDGE, KIND_NONE
from dembox.engine.simulation import ENERGY_KEYS, Simulation
from dembox.model import build_model

FRICTIONLESS_BB = dict(BRICK_BRICK, mu=0.0)
FRICTIONLESS_BS = dict(BRICK_SUPPORT, mu=0.0)


def simulation(doc) -> Simulation:
    sim = Simulation(build_model(scenario(doc)))
    sim.initialise()
    return sim


def crossed_slide(speed=-0.005, passage=0.02, duration=0.04):
    """A brick lying flat across another (long axes at 90 degrees, frictionless), sliding
    slowly along the lower one's long axis: the upper one's core (13 mm wide along x)
    starts overhanging the lower one's end (core to x = 14.5 mm), so the lower one's two
    end corners press into its face; at t = passage its edge passes those corners and the
    two edge crossings enter the edges' interiors: edge-edge contacts appear at the
    overlap the corners were carrying.  Slowly: a take-over is told from an approach only
    when its overlap exceeds the relative displacement of the step (here 5 mm/s x dt, about
    0.05 um, against a resting overlap of 0.15-1.2 um)."""
    doc = base_scenario(duration=duration)
    add_pair(doc, "brick", "forex", FRICTIONLESS_BS)
    add_pair(doc, "brick", "brick", FRICTIONLESS_BB)
    floor(doc)
    x0 = 0.0145 - 0.0065 - speed * passage
    doc["bodies"] = [
        {"shape": "brick", "material": "brick", "position": [0.0, 0.005 - 1e-7, 0.0],
         "orientation_deg": [90.0, 0.0, 0.0]},
        {"shape": "brick", "material": "brick", "position": [x0, 0.013 - 2e-7, 0.0],
         "orientation_deg": [90.0, 90.0, 0.0], "velocity": [speed, 0.0, 0.0]}]
    return doc


def budget(sim) -> float:
    """kinetic + potential + elastic + dissipated: what closes without the added term."""
    e = sim.energies()
    return e["kinetic"] + e["potential"] + e["elastic"] + e["dissipated"]


def test_energy_keys_are_the_energies():
    """The checkpoint layout of initial_energy follows ENERGY_KEYS."""
    sim = simulation(crossed_slide())
    assert tuple(sorted(sim.energies())) == ENERGY_KEYS


def test_edge_crossing_entering_is_a_takeover_on_the_unloading_line():
    """Step by step through the passage: the two edge-edge groups of the crossings start
    touching at an overlap beyond the step's relative displacement bound (take-overs),
    with fn = en2 kn h exactly (any other new contact starts on the loading line), and
    their elastic energy en2 kn h^2 / 2 is what the added term grows by.  The
    budget with the added term closes across each take-over step: the jump of
    kinetic + potential + elastic + dissipated over the step equals the energy added
    (relative 1e-3: the integration error of one step of a resting contact is some
    1e-6 of it), whereas the loading-line start booked kn h^2 / 2, 1 / en2 = 7.7 times
    more, as dissipated and gave the bodies 7.7 times the force."""
    sim = simulation(crossed_slide())
    kn, en2 = FRICTIONLESS_BB["kn"], FRICTIONLESS_BB["en2"]
    sim.advance(int(round(0.015 / sim.dt)))
    assert sim.energies()["added"] == 0.0      # resting and sliding flat: no take-over yet
    takeovers = []
    for _ in range(int(round(0.01 / sim.dt))):
        c = sim.contacts_
        before = {(int(c.body_i[g]), int(c.body_j[g]), int(c.key[g])): (int(c.kind[g]), float(c.added_handover[g]))
                  for g in range(c.kind.size)}
        budget0, added0 = budget(sim), sim.energies()["added"]
        sim.advance(1)
        c = sim.contacts_
        for g in range(c.kind.size):
            kind0, group_added0 = before.get((int(c.body_i[g]), int(c.body_j[g]), int(c.key[g])), (0, 0.0))
            if c.kind[g] == KIND_NONE or kind0 != KIND_NONE:
                continue
            h = float(c.overlap[g])
            if c.added_handover[g] == group_added0:     # a contact by approach: the loading line
                assert c.fn[g] == pytest.approx(kn * h, rel=1e-12)
                continue
            assert c.fn[g] == pytest.approx(en2 * kn * h, rel=1e-12)
            assert c.added_handover[g] - group_added0 == pytest.approx(0.5 * en2 * kn * h * h, rel=1e-9)
            takeovers.append((int(c.kind[g]), h, budget(sim) - budget0, sim.energies()["added"] - added0))
    kinds = [k for k, *_ in takeovers]
    assert kinds.count(KIND_EDGE_EDGE) == 2, takeovers       # the two crossings, z = +-6.5 mm
    for _, h, jump, added in takeovers:
        assert h > 1e-7                   # the resting overlap, not an approach of 0.05 um
        assert jump == pytest.approx(added, rel=1e-3), (h, jump, added)


def test_takeover_budget_closes_over_the_passage():
    """Over the whole slide (two take-overs, the corners leaving), total = kinetic +
    potential + elastic + dissipated - added stays at its initial value to 1e-3 of the
    added energy plus 1e-12 J (rounding of the 0.1 mJ potential energy); without the
    added term the budget would be off by the added energy itself."""
    sim = simulation(crossed_slide())
    e0 = sim.energies()
    sim.advance(int(round(0.04 / sim.dt)))
    e1 = sim.energies()
    assert e1["added"] > 0.0
    assert abs(e1["total"] - e0["total"]) <= 1e-3 * e1["added"] + 1e-12
    assert abs(budget(sim) - (e0["total"] + e1["added"])) <= 1e-3 * e1["added"] + 1e-12


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_genuine_impacts_are_never_takeovers(seed):
    """A brick dropped at a random orientation on the plate, and a crossed brick dropped
    on another one (edge-edge contacts of crossing edges appear by approach): the contacts
    start within one step's approach, so none is a take-over (added stays exactly 0) and
    every new contact starts on the loading line (fn = kn h)."""
    rng = np.random.default_rng(seed)
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    doc = base_scenario(duration=0.05)
    add_pair(doc, "brick", "forex", BRICK_SUPPORT)
    add_pair(doc, "brick", "brick", BRICK_BRICK)
    floor(doc)
    doc["bodies"] = [
        {"shape": "brick", "material": "brick", "position": [0.0, 0.005 - 1e-7, 0.0],
         "orientation_deg": [90.0, 0.0, 0.0]},
        {"shape": "brick", "material": "brick", "position": [0.002, 0.0135, 0.001],
         "orientation_deg": [90.0, 90.0 + 5.0 * seed, 0.0], "velocity": [0.0, -0.5, 0.0]},
        {"shape": "brick", "material": "brick", "position": [0.2, 0.03, 0.0], "orientation": q.tolist(),
         "velocity": [0.0, -1.0, 0.0], "angular_velocity": rng.normal(scale=5.0, size=3).tolist()}]
    sim = simulation(doc)
    kn = {0: BRICK_BRICK["kn"], 1: BRICK_SUPPORT["kn"]}
    new_contacts = 0
    for _ in range(int(round(0.05 / sim.dt))):
        c = sim.contacts_
        before = {(int(c.body_i[g]), int(c.body_j[g]), int(c.key[g])) for g in np.flatnonzero(c.kind != 0)}
        sim.advance(1)
        c = sim.contacts_
        for g in np.flatnonzero(c.kind != 0):
            if (int(c.body_i[g]), int(c.body_j[g]), int(c.key[g])) in before:
                continue
            new_contacts += 1
            k = kn[int(c.body_j[g] >= sim.model.nfree)]
            assert c.fn[g] == pytest.approx(k * c.overlap[g], rel=1e-12)
        assert sim.energies()["added"] == 0.0
    assert new_contacts >= 8          # the corners and crossings of both impacts


def test_checkpoint_without_takeover_terms_restores():
    """A checkpoint written before take-overs were booked (no contact_added_handover, four
    energy accumulators, initial_energy without the added terms) restores with nothing
    added so far and runs on exactly as the current checkpoint does."""
    sim = simulation(crossed_slide())
    sim.advance(int(round(0.01 / sim.dt)))
    ck = sim.checkpoint()
    assert np.all(ck["contact_added_handover"] == 0.0)
    old = dict(ck)
    del old["contact_added_handover"]
    old["energy_acc"] = ck["energy_acc"][:4].copy()
    keys = ENERGY_KEYS
    old["initial_energy"] = np.array([sim.initial_energy[k] for k in keys if not k.startswith("added")])
    runs = []
    for c in (ck, old):
        s = Simulation(build_model(scenario(crossed_slide())))
        s.restore(c)
        s.advance(int(round(0.02 / s.dt)))
        runs.append(s)
    a, b = runs
    assert np.array_equal(a.state.pos, b.state.pos) and np.array_equal(a.contacts_.fn, b.contacts_.fn)
    assert a.energies() == b.energies()
    assert b.initial_energy["added"] == 0.0 and b.energy_acc.shape[0] == N_ENERGY_ACC


def test_corner_hops_in_an_aligned_column_add_and_remove_the_same_energy():
    """20 bricks stacked exactly aligned (corners on corners, docs/physics.md "Hand-overs"):
    once settled (0.5 s), the corner contacts keep hopping between the two vertices'
    groups; each hop is a take-over and a hand-back, so over the next 0.6 s the net added
    energy does not grow and the dissipation stays at the scale of the column's rocking
    (its kinetic energy, 2e-7 to 4e-7 J at physics version 5, 1e-8 J before; measured
    2.4e-7 J, 2e-8 J before), where booking every hop as a loading from zero and an
    opening dissipated the hopping contacts' elastic energy each time (about 1e-3 J in
    0.3 s while the column settles).  The budget closes to 2e-4 of the column's 0.1 J
    potential energy: the bookkeeping's O(dt) error at each contact event of the settling
    (measured 1.45e-4 at physics version 5, where the column settles for longer, 6e-5 at
    version 4; on the small ordered pour both versions close to 6.2-6.5e-4 of the energy
    that flowed)."""
    from test_extreme import _column
    sim = simulation(_column(20, 0.0))
    sim.advance(int(round(0.5 / sim.dt)))
    e1 = sim.energies()
    sim.advance(int(round(0.6 / sim.dt)))
    e2 = sim.energies()
    assert abs(e2["added"] - e1["added"]) <= 1e-9
    assert 0.0 <= e2["dissipated"] - e1["dissipated"] < 1e-6
    assert abs(e2["total"] - sim.initial_energy["total"]) < 2e-4 * abs(e2["potential"])


def test_loading_handover_starts_takeovers_from_zero_force():
    """[simulation] handover = "loading" (the paper's and Rockable's): the same two edge
    crossings take over at fn = 0 exactly, then load at kn from there; the added term
    still grows by en2 kn h^2 / 2 each (the elastic energy the budget counts for them), so
    the budget closes over the passage as with the default (1e-3 of the added energy)."""
    doc = crossed_slide()
    doc["simulation"]["handover"] = "loading"
    sim = simulation(doc)
    kn, en2 = FRICTIONLESS_BB["kn"], FRICTIONLESS_BB["en2"]
    e0 = sim.energies()
    sim.advance(int(round(0.015 / sim.dt)))
    starts = []
    for _ in range(int(round(0.01 / sim.dt))):
        c = sim.contacts_
        before = {(int(c.body_i[g]), int(c.body_j[g]), int(c.key[g])): (int(c.kind[g]), float(c.added_handover[g]))
                  for g in range(c.kind.size)}
        sim.advance(1)
        c = sim.contacts_
        for g in range(c.kind.size):
            kind0, group_added0 = before.get((int(c.body_i[g]), int(c.body_j[g]), int(c.key[g])), (0, 0.0))
            if c.kind[g] == KIND_NONE or kind0 != KIND_NONE or c.added_handover[g] == group_added0:
                continue
            h = float(c.overlap[g])
            assert c.fn[g] == 0.0 and c.fn_applied[g] == 0.0
            assert c.added_handover[g] - group_added0 == pytest.approx(0.5 * en2 * kn * h * h, rel=1e-9)
            starts.append(int(c.kind[g]))
    assert starts.count(KIND_EDGE_EDGE) == 2, starts
    sim.advance(int(round(0.015 / sim.dt)))
    e1 = sim.energies()
    assert abs(e1["total"] - e0["total"]) <= 1e-3 * e1["added"] + 1e-12


def test_handover_mode_is_checked():
    from dembox.scenario import ScenarioError
    doc = crossed_slide()
    doc["simulation"]["handover"] = "sideways"
    with pytest.raises(ScenarioError) as err:
        scenario(doc)
    msg = str(err.value)
    assert "simulation.handover" in msg and '"unloading" or "loading"' in msg and "sideways" in msg
