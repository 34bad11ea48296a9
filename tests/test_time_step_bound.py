"""The time step bound checked (issue 19, item 4; dembox.accuracy.stiffness): the highest
frequency of the contact network, from its assembled stiffness and the bodies' masses and
inertias, against an analytic case and against the critical step dt = "auto" assumes."""
from __future__ import annotations

import math

import pytest

from conftest import BRICK, BRICK_BRICK, BRICK_SUPPORT, add_pair, base_scenario, floor, scenario
from dembox.accuracy.stiffness import network_limit
from dembox.engine.simulation import Simulation
from dembox.model import build_model


def settled(doc, steps=3000):
    model = build_model(scenario(doc))
    sim = Simulation(model)
    sim.initialise()
    sim.advance(steps)
    return sim


def test_a_sphere_on_a_plate_has_the_frequencies_of_theory():
    """One contact point: the normal mode sqrt(kn / m) and the rolling mode
    sqrt(kt (1 / m + l^2 / I)) = sqrt(3.5 kt / m) for l = r (I = 2/5 m r^2); with kt = 0.4 kn the
    rolling one is the highest.  The lever arm is the distance to the contact point, r less
    about half the static overlap (7 nm here): 1e-6."""
    r = 0.01
    doc = base_scenario()
    doc["shapes"] = {"ball": {"type": "sphere", "radius": r}}
    add_pair(doc, "brick", "forex", dict(kn=1.0e7, en2=0.53, kt_kn=0.4, mu=0.5))
    floor(doc)
    doc["bodies"] = [{"shape": "ball", "material": "brick", "position": [0.0, 0.001 + r - 1e-8, 0.0]}]
    sim = settled(doc, 200)
    lim = network_limit(sim)
    m = float(sim.model.geometry.mass[0])
    assert lim.contacts == 1 and lim.dof == 6
    assert lim.omega_max == pytest.approx(math.sqrt(3.5 * 0.4e7 / m), rel=1e-6)


def test_the_critical_step_is_conservative_for_a_resting_stack():
    """Three bricks stacked flat on the plate, settled: every contact point of the stack in the
    network.  The model's critical step must not exceed the network's stable step 2 / w_max
    (its estimate is an upper bound of the frequency), and dt = "auto" must step at least
    4 times below it (the 0.25 safety factor, measured, not assumed)."""
    doc = base_scenario()
    add_pair(doc, "brick", "forex", BRICK_SUPPORT)
    add_pair(doc, "brick", "brick", BRICK_BRICK)
    floor(doc)
    h = BRICK[2]
    doc["bodies"] = [{"shape": "brick", "material": "brick", "position": [0.0, 0.001 + h / 2 + k * h - 1e-7 * (k + 1), 0.0],
                      "orientation_deg": [90.0, 0.0, 0.0]} for k in range(3)]
    sim = settled(doc, 3000)
    lim = network_limit(sim)
    assert lim.contacts >= 12                       # 4 corners per face, at least
    assert lim.estimate_ratio <= 1.0, lim
    assert lim.margin >= 4.0, lim
