"""output.fields: only the snapshot fields asked for are gathered and stored; the extra
fields (contact force, torque, coordination) carry physics that can be checked."""
from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from conftest import BRICK_BRICK, BRICK_SUPPORT, add_pair, base_scenario, floor, write_scenario
from dembox.cli import main
from dembox.run import run_scenario
from dembox.scenario import ScenarioError, parse_scenario
from dembox.store import read_run

import tomli_w

G = 9.81


def stack_doc(fields=None, duration=0.4):
    """Two bricks stacked flat (8 mm side along y) on the floor (surface y = 1 mm), released 0.5 mm above their
    rest heights."""
    doc = base_scenario(duration=duration)
    doc["output"]["snapshot_every"] = 0.01
    doc["output"]["checkpoint_every"] = 0.1
    if fields is not None:
        doc["output"]["fields"] = fields
    doc["bodies"] = [
        {"shape": "brick", "material": "brick", "position": [0.0, 0.0055, 0.0],
         "orientation_deg": [90.0, 0.0, 0.0]},
        {"shape": "brick", "material": "brick", "position": [0.002, 0.0140, 0.001],
         "orientation_deg": [90.0, 0.0, 0.0]},
    ]
    add_pair(doc, "brick", "forex", BRICK_SUPPORT)
    add_pair(doc, "brick", "brick", BRICK_BRICK)
    floor(doc)
    return doc


def test_default_fields_are_the_state(tmp_path):
    doc = stack_doc(duration=0.02)
    out = tmp_path / "default.h5"
    run_scenario(parse_scenario(tomli_w.dumps(doc)), out, quiet=True)
    with read_run(out) as run:
        assert sorted(run.series("snapshots")) == ["angular_velocity", "orientation", "position", "time",
                                                   "velocity"]


def test_only_the_fields_asked_for_are_stored_and_they_hold_the_statics(tmp_path):
    fields = ["coordination", "position", "contact_force", "orientation", "contact_torque"]
    doc = stack_doc(fields)
    out = tmp_path / "stack.h5"
    sc = parse_scenario(tomli_w.dumps(doc))
    assert sc.output.fields == ("position", "orientation", "contact_force", "contact_torque", "coordination")
    run_scenario(sc, out, quiet=True)
    with read_run(out) as run:
        snaps = run.series("snapshots")
        units = run.units("snapshots")
        m = np.asarray(run.model["bodies"]["mass"], float)
    assert sorted(snaps) == sorted(fields + ["time"])
    assert units["contact_force"] == "N" and units["contact_torque"] == "N m" and units["coordination"] == "1"
    # at rest (0.4 s, the bounces die out in ~50 ms): the lower brick touches floor and brick,
    # the upper one touches the lower one only
    assert snaps["coordination"][-1].tolist() == [2, 1]
    F = snaps["contact_force"][-1]
    # statics: each brick's contact forces balance its weight; the residual is the
    # oscillation left after 0.35 s of damping by en2 (well under 1 % of m g)
    np.testing.assert_allclose(F[:, 1], m * G, rtol=1e-2)
    assert np.all(np.abs(F[:, [0, 2]]) < 1e-2 * m[:, None] * G)
    # and the tipping torques balance (about the centre of mass, gravity exerts none).  The
    # twist about the vertical is left out: the incremental tangential springs store no
    # damping, so a small twist oscillation survives (about 0.2 lever·m g here).
    lever = 0.0155 * m * G                       # the largest torque one contact point could give
    assert np.all(np.abs(snaps["contact_torque"][-1][:, [0, 2]]) < 1e-2 * lever[:, None])


def test_analyse_works_without_velocities(tmp_path):
    doc = stack_doc(["position", "orientation"], duration=0.05)
    out = tmp_path / "lean.h5"
    run_scenario(parse_scenario(tomli_w.dumps(doc)), out, quiet=True)
    nc = tmp_path / "lean.nc"
    r = CliRunner().invoke(main, ["analyse", str(out), "-o", str(nc), "--quiet"])
    assert r.exit_code == 0, r.output
    import xarray as xr
    with xr.open_dataset(nc) as ds:
        assert np.isfinite(float(ds["X_CM"])) and float(ds["H"]) > 0.015
        assert np.all(np.isnan(ds["cm_vx"].values))
    r = CliRunner().invoke(main, ["info", str(out), "--rebound"])
    assert r.exit_code == 2 and "velocity" in r.output


@pytest.mark.parametrize("fields,key,fragment", [
    ("position", "output.fields", "an array of field names"),
    (["position", "orientation", "speed"], "output.fields[2]", '"speed"'),
    (["position", "orientation", "velocty"], "output.fields[2]", "did you mean 'velocity'"),
    (["position", "orientation", "position"], "output.fields[2]", "twice"),
    (["position", "velocity"], "output.fields", '"orientation"'),
    (["position", "orientation", 3], "output.fields[2]", "an integer"),
])
def test_bad_fields_are_refused_with_the_key(fields, key, fragment):
    doc = stack_doc(fields)
    with pytest.raises(ScenarioError) as e:
        parse_scenario(tomli_w.dumps(doc))
    msg = str(e.value)
    assert key in msg and fragment in msg, msg
