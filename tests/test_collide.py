"""[[interactions]] collide = false: bodies of a pair that pass through each other.

The reference is independence: N blocks that do not collide with each other, released
together on a floor, must each move exactly as the same block released alone (the floor
is the only thing each touches), to the last bit; the same blocks with a law between them
must not (they stack).  The refusals name the key."""
from __future__ import annotations

import copy
import tomllib

import numpy as np
import pytest
import tomli_w

from dembox.engine.simulation import Simulation
from dembox.model import build_model
from dembox.scenario import parse_scenario

from test_scenario import EXAMPLE, refuse

BRICK_BRICK = {"pair": ["brick", "brick"], "kn": 1.0e5, "en2": 0.53, "kt_kn": 0.42, "mu": 0.46}
#: three bricks above the same spot of the floor, tilted and spinning differently
BODIES = [
    {"position": [0.0, 0.012, 0.0], "orientation_deg": [10.0, 0.0, 5.0], "velocity": [0.1, 0.0, 0.0]},
    {"position": [0.002, 0.030, 0.001], "orientation_deg": [0.0, 30.0, 20.0], "angular_velocity": [0.0, 0.0, 4.0]},
    {"position": [-0.001, 0.050, 0.0], "orientation_deg": [45.0, 10.0, 0.0], "velocity": [0.0, -0.2, 0.1]},
]


def _doc(bodies, brick_brick):
    d = tomllib.loads(EXAMPLE)
    d["simulation"]["dt"] = "auto"
    d["bodies"] = [dict({"shape": "brick", "material": "brick"}, **b) for b in bodies]
    if brick_brick is not None:
        d["interactions"].append(brick_brick)
    return d


def _simulation(d):
    sim = Simulation(build_model(parse_scenario(tomli_w.dumps(d), source="<collide>")))
    sim.initialise()
    return sim


def test_blocks_that_do_not_collide_move_as_if_alone():
    together = _simulation(_doc(BODIES, {"pair": ["brick", "brick"], "collide": False}))
    steps = int(0.25 / together.dt)      # the three land, bounce and settle on the floor
    together.advance(steps)
    assert together.rebuilds > 1
    for k, body in enumerate(BODIES):
        alone = _simulation(_doc([body], None))
        assert alone.dt == together.dt    # the same step: brick/forex sets it in both
        alone.advance(steps)
        for field in ("pos", "quat", "vel", "angmom"):
            np.testing.assert_array_equal(getattr(together.state, field)[k], getattr(alone.state, field)[0],
                                          err_msg=f"body {k} {field}")
    # all three came to the floor (through each other): the lowest core point at the floor
    assert np.ptp(together.state.pos[:3, 1]) < 0.01
    assert together.contact_counts()["body_body"] == 0 and together.contact_counts()["body_support"] > 0


def test_the_same_blocks_with_a_law_land_on_each_other():
    sim = _simulation(_doc(BODIES, BRICK_BRICK))
    touched = 0
    for _ in range(50):
        sim.advance(int(0.001 / sim.dt))
        touched = max(touched, sim.contact_counts()["body_body"])
    assert touched > 0
    # at 0.05 s the second brick lies on the first (it topples off later): its centre a
    # brick's thickness above the first's, where alone it would lie on the floor
    assert sim.state.pos[1, 1] - sim.state.pos[0, 1] > 0.01


def test_no_law_keys_with_collide_false():
    d = _doc(BODIES[:2], {"pair": ["brick", "brick"], "collide": False, "kn": 1.0e5})
    refuse(d, "interactions[1].kn", "does not collide", "kn")


def test_collide_must_be_a_boolean():
    refuse(_doc(BODIES[:2], {"pair": ["brick", "brick"], "collide": "no"}), "interactions[1].collide",
           "true or false")


def test_a_stage_cannot_override_a_pair_that_does_not_collide():
    d = _doc(BODIES[:2], {"pair": ["brick", "brick"], "collide": False})
    del d["simulation"]["duration"]          # (the stages give it)
    d["stages"] = [{"name": "one", "duration": 0.1,
                    "interactions": [{"pair": ["brick", "brick"], "mu": 0.1}]}]
    refuse(d, "stages[0].interactions[0].pair", "collides")


def test_collide_true_is_the_default_and_the_law_is_required():
    refuse(_doc(BODIES[:2], {"pair": ["brick", "brick"], "collide": True}), "interactions[1].kn",
           "a positive stiffness", "missing")
    sc = parse_scenario(tomli_w.dumps(_doc(BODIES[:2], copy.deepcopy(BRICK_BRICK))), source="<collide>")
    assert all(it.collide for it in sc.interactions)


def test_the_run_file_stores_which_pairs_collide(tmp_path):
    import h5py

    from dembox.run import run_scenario
    d = _doc(BODIES[:2], {"pair": ["brick", "brick"], "collide": False})
    d["simulation"]["duration"] = 0.002
    run_scenario(parse_scenario(tomli_w.dumps(d), source="<collide>"), tmp_path / "run.h5", quiet=True)
    with h5py.File(tmp_path / "run.h5", "r") as f:
        ds = f["model/interactions/collide"]
        collide = ds[...]
        assert ds.attrs["units"] == "1"
    names = build_model(parse_scenario(tomli_w.dumps(d), source="<collide>")).material_names
    b, s = names.index("brick"), names.index("forex")
    assert collide[b, b] == 0 and collide[b, s] == 1 and collide[s, b] == 1


def test_dembox_check_says_which_pairs_do_not_collide(tmp_path):
    from click.testing import CliRunner

    from dembox.cli import main
    path = tmp_path / "ensemble.toml"
    path.write_text(tomli_w.dumps(_doc(BODIES, {"pair": ["brick", "brick"], "collide": False})))
    r = CliRunner().invoke(main, ["check", str(path)])
    assert r.exit_code == 0, r.output
    assert "brick / brick: do not collide (collide = false)" in r.output
    assert "brick / forex: kn = 100000 N/m" in r.output
    bad = _doc(BODIES, {"pair": ["brick", "brick"], "collide": False, "mu": 0.3})
    path.write_text(tomli_w.dumps(bad))
    r = CliRunner().invoke(main, ["check", str(path)])
    assert r.exit_code == 2 and "interactions[1].mu" in r.output
