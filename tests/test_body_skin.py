"""Per-body skins (Simulation.next_skins): a fast body lists its neighbours farther ahead, so
its lists last about as many steps whatever its speed, and no contact is found late.

The reference is the same run with every body at the configured skin (SKIN_STEPS = 0, the
rule before per-body skins): the lists only decide which pairs are looked at, never a
force, so both runs must agree to the last bit while the per-body skins rebuild far less."""
from __future__ import annotations

import tomllib

import numpy as np
import pytest
import tomli_w

from dembox.engine import simulation as simulation_module
from dembox.engine.simulation import Simulation
from dembox.model import build_model
from dembox.scenario import parse_scenario

from test_scenario import EXAMPLE

SKIN_STEPS = simulation_module.SKIN_STEPS


def _fast_scene():
    """A brick skimming the floor at 20 m/s into a second brick lying on it, a third
    spinning down from above: fast body-support and body-body approaches."""
    d = tomllib.loads(EXAMPLE)
    d["simulation"]["dt"] = "auto"
    d["interactions"].append({"pair": ["brick", "brick"], "kn": 1.0e5, "en2": 0.53, "kt_kn": 0.42, "mu": 0.46})
    d["bodies"] = [
        {"shape": "brick", "material": "brick", "position": [-0.25, 0.0095, 0.0], "velocity": [20.0, -0.5, 0.0],
         "orientation_deg": [0.0, 0.0, 3.0]},
        {"shape": "brick", "material": "brick", "position": [0.05, 0.0086, 0.002]},
        {"shape": "brick", "material": "brick", "position": [0.04, 0.08, 0.0], "velocity": [0.0, -3.0, 0.0],
         "angular_velocity": [20.0, 0.0, 30.0]},
    ]
    return d


def _run(d, steps, skin_steps, monkeypatch):
    monkeypatch.setattr(simulation_module, "SKIN_STEPS", skin_steps)
    sim = Simulation(build_model(parse_scenario(tomli_w.dumps(d), source="<skin>")))
    sim.initialise()
    touched = 0
    largest_skin = 0.0
    for _ in range(steps // 50):
        sim.advance(50)
        touched = max(touched, sim.contact_counts()["body_body"])
        largest_skin = max(largest_skin, float(np.max(sim.body_skin[: sim.model.nfree])))
    return sim, touched, largest_skin


def test_fast_bodies_rebuild_less_with_the_same_bits(monkeypatch):
    d = _fast_scene()
    steps = 3000           # the skimming brick crosses the floor and hits the second one
    fixed, touched_fixed, skin_fixed = _run(d, steps, 0, monkeypatch)
    adaptive, touched, skin = _run(d, steps, SKIN_STEPS, monkeypatch)
    assert touched > 0 and touched_fixed == touched              # the bricks met, in both runs
    assert skin_fixed == pytest.approx(fixed.skin) and skin > 4.0 * adaptive.skin
    for field in ("pos", "quat", "vel", "angmom"):
        np.testing.assert_array_equal(getattr(adaptive.state, field), getattr(fixed.state, field), err_msg=field)
    assert adaptive.rebuilds * 3 < fixed.rebuilds


def test_a_skin_never_exceeds_the_body_size(monkeypatch):
    d = _fast_scene()
    d["bodies"][0]["velocity"] = [300.0, 0.0, 0.0]      # would want a skin of metres
    sim = Simulation(build_model(parse_scenario(tomli_w.dumps(d), source="<skin>")))
    sim.initialise()
    sim.advance(20)
    geo = sim.model.geometry
    reach = geo.core_radius[0] + geo.radius[0]
    assert sim.body_skin[0] == pytest.approx(max(reach, sim.skin))
    assert np.all(sim.body_skin[: sim.model.nfree] >= sim.skin)


def test_a_resumed_run_keeps_the_skins_of_its_lists(monkeypatch):
    d = _fast_scene()
    sim, _, _ = _run(d, 400, SKIN_STEPS, monkeypatch)
    ck = sim.checkpoint()
    assert "body_skin" in ck
    sim.advance(700)
    other = Simulation(build_model(parse_scenario(tomli_w.dumps(d), source="<skin>")))
    other.restore(ck)
    np.testing.assert_array_equal(other.body_skin, ck["body_skin"])
    other.advance(700)
    np.testing.assert_array_equal(other.state.pos, sim.state.pos)
    assert other.rebuilds == sim.rebuilds
