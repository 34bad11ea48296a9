"""A jointed fill in a scenario: its blocks start touching without overlap (dembox check),
fall together without a contact force between them, and bad joint sets are refused with
their key."""
from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from conftest import add_pair, base_scenario, scenario, write_scenario
from dembox.cli import main
from dembox.model import build_model
from dembox.scenario import ScenarioError

LAW = dict(kn=1.0e5, en2=0.5, kt_kn=0.4, mu=0.5)
OBLIQUE = [{"dip": 35.0, "dip_direction": 20.0, "spacing": 0.05, "random_offset": True},
           {"dip": 70.0, "dip_direction": 140.0, "spacing": 0.06, "scatter": 0.2},
           {"dip": 80.0, "dip_direction": 260.0, "spacing": 0.07, "random_offset": True}]


def jointed_doc(joints=OBLIQUE, **fill) -> dict:
    doc = base_scenario(duration=0.02)
    doc["materials"]["rock"] = {"density": 2600.0}
    add_pair(doc, "rock", "rock", LAW)
    del doc["bodies"]
    f = {"name": "mass", "type": "jointed", "material": "rock", "radius": 0.002, "seed": 5,
         "region": {"size": [0.2, 0.15, 0.12], "position": [0.0, 1.0, 0.0], "orientation_deg": [10.0, 20.0, 0.0]},
         "joints": joints}
    f.update(fill)
    doc["fills"] = [f]
    return doc


def test_jointed_blocks_touch_without_overlap(tmp_path):
    path = write_scenario(jointed_doc(), tmp_path / "j.toml")
    res = CliRunner().invoke(main, ["check", path])
    assert res.exit_code == 0, res.output
    assert "initial overlaps: none" in res.output
    assert "contact point(s) touch" in res.output        # they do touch along their faces
    assert "fill 'mass': jointed" in res.output


def test_jointed_mass_falls_freely_as_one_body():
    """Touching at zero overlap, the blocks exert no force on each other: in free fall every
    block keeps v = g t and no rotation (to rounding)."""
    from dembox.engine.simulation import Simulation
    sc = scenario(jointed_doc())
    model = build_model(sc)
    assert model.nfree > 20
    sim = Simulation(model)
    n = 200
    sim.initialise()
    sim.advance(n)
    t = n * model.time_step.dt
    v = sim.state.vel[:model.nfree]
    assert np.allclose(v, [0.0, -9.81 * t, 0.0], rtol=0, atol=1e-9 * 9.81 * t)
    assert np.max(np.abs(sim.state.angvel[:model.nfree])) < 1e-9


def test_jointed_volumes_add_up_to_the_region():
    sc = scenario(jointed_doc())
    jm = sc.fills[0].members
    total = sum(c.volume for c in jm.cells) + jm.dropped_volume
    assert total == pytest.approx(0.2 * 0.15 * 0.12, rel=1e-9)
    model = build_model(sc)
    # each body's swept volume is its cell less the rounding of its edges and corners: never
    # more, and the cores eroded by r = 2 mm from cells of about 5 cm lose a few per cent
    vols = model.geometry.mass[:model.nfree] / 2600.0
    cells = np.array([c.volume for c in jm.cells])
    assert np.all(vols <= cells * (1 + 1e-12))
    assert 0.9 < vols.sum() / cells.sum() < 1.0


@pytest.mark.parametrize("joints, key", [
    ([{"dip": 30.0, "dip_direction": 10.0, "spacing": 0.05}, {"dip": 30.0, "dip_direction": 10.3, "spacing": 0.05}],
     "fills[0].joints[1].dip"),
    ([{"dip": 30.0, "dip_direction": 10.0, "spacing": 0.0}], "fills[0].joints[0].spacing"),
    ([{"dip": 30.0, "dip_direction": 10.0, "spacing": 5.0}], "fills[0].joints[0].spacing"),
    ([{"dip": 95.0, "dip_direction": 10.0, "spacing": 0.05}], "fills[0].joints[0].dip"),
    ([{"dip": 30.0, "dip_direction": 360.0, "spacing": 0.05}], "fills[0].joints[0].dip_direction"),
    ([{"dip": 30.0, "dip_direction": 10.0, "spacing": 0.05, "scatter": 0.6}], "fills[0].joints[0].scatter"),
    ([{"normal": [0.0, 0.0, 0.0], "spacing": 0.05}], "fills[0].joints[0].normal"),
    ([{"dip": 30.0, "spacing": 0.05}], "fills[0].joints[0].dip_direction"),
    ([], "fills[0].joints"),
])
def test_bad_joint_sets_are_refused_with_their_key(joints, key):
    with pytest.raises(ScenarioError) as e:
        scenario(jointed_doc(joints))
    assert e.value.key == key, str(e.value)


def test_a_radius_too_large_for_every_block_is_refused():
    with pytest.raises(ScenarioError) as e:
        scenario(jointed_doc(radius=0.05))
    assert e.value.key in ("fills[0].joints", "fills[0].radius"), str(e.value)
