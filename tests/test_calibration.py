"""Calibration from impacts: tracks files, free flight, synthetic films and their identification.

The chain synth-impact -> identify is checked against the simulated truth; one short
launch (scenarios/calibration/support_3.toml, filmed 40 ms before and 50 ms after the
impact) keeps it to a few seconds.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from conftest import BRICK_SUPPORT, add_pair, base_scenario, scenario
from dembox.calibration.block import make_block
from dembox.calibration.errors import InputError
from dembox.calibration.identify import identify
from dembox.calibration.rigid import matrix_to_rotvec, rotations, rotvec_to_matrix
from dembox.calibration.synth import synth_impact
from dembox.calibration.tracks import format_tracks, parse_tracks
from dembox.cli import main

ROOT = Path(__file__).resolve().parents[1]
LAUNCH = ROOT / "scenarios" / "calibration" / "support_3.toml"
BRICK_TABLE = {"type": "box", "size": [0.031, 0.015, 0.008], "radius": 0.001}


@pytest.fixture(scope="module")
def film():
    return synth_impact(LAUNCH, noise=3e-4, point_error=3e-4, seed=5, before=0.04, after=0.05)


@pytest.fixture(scope="module")
def identified(film):
    tracks = parse_tracks(format_tracks(film.rows), "film.csv")
    return identify(tracks, film.block)


# ------------------------------------------------------------------ tracks files
GOOD = "time,camera,point,horizontal,vertical\n0.0,1,A1,0.01,0.02\n0.001,1,A1,0.011,0.021\n"


def test_tracks_parse_any_column_order_and_comments():
    t = parse_tracks("# a comment\n\npoint,vertical,time,horizontal,camera\nA1,0.02,0.0,0.01,2\n", "x.csv")
    assert t.n == 1 and t.camera[0] == 2 and t.names == ["A1"]
    assert t.coords[0].tolist() == [0.01, 0.02] and t.time[0] == 0.0


@pytest.mark.parametrize("text, key, found", [
    ("time,camera,point,horizontal\n0,1,A,0\n", "x.csv:1", "no column 'vertical'"),
    ("time,camera,point,horizontal,vertical,extra\n", "x.csv:1", "an unknown column 'extra'"),
    (GOOD + "0.002,3,A1,0.0,0.0\n", "x.csv:4:camera", "'3'"),
    (GOOD + "0.002,1,A1,abc,0.0\n", "x.csv:4:horizontal", "'abc'"),
    (GOOD + "0.002,1,A1,0.0,nan\n", "x.csv:4:vertical", "'nan'"),
    (GOOD + "0.002,1,,0.0,0.0\n", "x.csv:4:point", "an empty cell"),
    (GOOD + "0.002,1,A1,0.0\n", "x.csv:4", "4 cells"),
    (GOOD + "0.001,1,A1,0.0,0.0\n", "x.csv:4:time", "a second row"),
    ("time,camera,point,horizontal,vertical\n", "x.csv", "none"),
])
def test_tracks_errors_say_where_what_and_found(text, key, found):
    with pytest.raises(InputError) as e:
        parse_tracks(text, "x.csv")
    assert e.value.key == key
    assert found in e.value.found


def test_identify_refuses_bad_tracks_with_status_2_and_no_output(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text(GOOD + "0.002,1,A1,0.0,oops\n")
    (tmp_path / "bad.block.toml").write_text('format = 1\n[shape]\ntype = "box"\nsize = [0.031, 0.015, 0.008]\n'
                                             'radius = 0.001\n[points]\nA1 = [0.0155, 0.0075, 0.004]\n')
    out = tmp_path / "out.toml"
    r = CliRunner().invoke(main, ["identify", str(bad), "-o", str(out)])
    assert r.exit_code == 2
    assert "bad.csv:4:vertical: expected a finite coordinate in metres, found 'oops'" in r.output
    assert not out.exists()
    r = CliRunner().invoke(main, ["identify", str(tmp_path / "none.csv"), "-o", str(out), "--block",
                                  str(tmp_path / "bad.block.toml")])
    assert r.exit_code == 2 and "error:" in r.output and not out.exists()


# ------------------------------------------------------------------ free flight
def test_torque_free_rotation_matches_the_engine():
    """rigid.rotations (RK4) and the engine's integrator agree on a tumbling brick."""
    doc = base_scenario(dt=1.0e-5, duration=0.1, gravity=[0.0, 0.0, 0.0])
    w0 = [4.0, 17.0, -9.0]
    doc["bodies"] = [{"shape": "brick", "material": "brick", "position": [0.0, 0.0, 0.0],
                      "orientation_deg": [20.0, -35.0, 70.0], "angular_velocity": w0}]
    from dembox.engine.simulation import Simulation
    from dembox.model import build_model
    from dembox.shapes import quat_to_matrix
    sim = Simulation(build_model(scenario(doc)))
    sim.initialise()
    R0 = quat_to_matrix(sim.state.quat[0])
    block = make_block(BRICK_TABLE)
    sim.advance(10000)
    Rs, ws = rotations(R0, w0, block.inertia_unit, [0.1, -0.05])
    R_engine = quat_to_matrix(sim.state.quat[0])
    assert np.linalg.norm(matrix_to_rotvec(Rs[0] @ R_engine.T)) < 1e-5
    assert np.allclose(ws[0], sim.state.angvel[0], atol=1e-4)
    # backwards then forwards again returns to the start
    Rb, wb = rotations(Rs[1], ws[1], block.inertia_unit, [0.05])
    assert np.linalg.norm(matrix_to_rotvec(Rb[0] @ R0.T)) < 1e-9
    assert np.allclose(wb[0], w0, atol=1e-8)


def test_rotation_vectors_round_trip():
    rng = np.random.default_rng(3)
    for _ in range(50):
        phi = rng.normal(size=3)
        phi *= rng.uniform(0, 3.1) / np.linalg.norm(phi)
        assert np.allclose(matrix_to_rotvec(rotvec_to_matrix(phi)), phi, atol=1e-9)


# ------------------------------------------------------------------ synthetic films and identification
def test_synthetic_film_is_two_orthogonal_projections(film):
    info = film.info
    assert info["frames"][1] >= 85 and info["frames"][2] >= 85
    rows = film.rows
    cams = {r[1] for r in rows}
    assert cams == {1, 2}
    seen = {(r[1], r[2]) for r in rows}
    assert seen == {(1, "A1"), (1, "A2"), (1, "A4"), (2, "A1"), (2, "A2"), (2, "A3")}
    times = sorted({r[0] for r in rows if r[1] == 1})
    assert np.allclose(np.diff(times), 1e-3)                       # 1000 frames per second
    t = film.truth
    assert t.truth["en2"] == BRICK_SUPPORT["en2"] and t.truth["pair"] == ["brick", "forex"]
    assert t.velocity_before[1] < 0 < t.velocity_after[1]


def test_identify_recovers_the_kinematics(film, identified):
    k, t = identified.kinematics, film.truth
    s = identified.summary
    assert s["converged"]
    assert 2.5e-4 < s["rms"] < 3.5e-4                              # the 0.3 mm noise, nothing more
    # impact times on both clocks (camera 2's frames are 0.4 ms late)
    for cam in (1, 2):
        assert abs(k.cameras[cam]["impact_time"] - t.cameras[cam]["impact_time"]) < 1e-4
    offset = k.cameras[1]["impact_time"] - k.cameras[2]["impact_time"]
    assert offset == pytest.approx(4e-4, abs=5e-5)
    assert np.allclose(k.position, t.position, atol=5e-4)
    assert np.allclose(k.velocity_before, t.velocity_before, atol=0.01)
    assert np.allclose(k.velocity_after, t.velocity_after, atol=0.02)
    assert np.allclose(k.angular_velocity_before, t.angular_velocity_before, atol=0.5)
    assert np.allclose(k.angular_velocity_after, t.angular_velocity_after, atol=1.0)
    assert np.linalg.norm(matrix_to_rotvec(k.rotation @ t.rotation.T)) < 0.03
    # the tracked points are refined, within their prior, around the nominal corners
    for name, p in k.block.points.items():
        assert 0 < np.linalg.norm(p - film.block.points[name]) < 1.5e-3
    # standard errors are reported for the 18 parameters and both impact times
    u = k.uncertainty
    assert all(math.isfinite(x) and x > 0 for x in u["velocity_before_m_s"] + u["angular_velocity_after_rad_s"])
    assert 0 < u["impact_time_camera1_s"] < 1e-3


def test_cli_synth_identify_chain(tmp_path):
    out = tmp_path / "l.csv"
    r = CliRunner().invoke(main, ["synth-impact", str(LAUNCH), "-o", str(out), "--before", "0.03", "--after",
                                  "0.04", "--noise", "2e-4", "--seed", "3"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "l.block.toml").exists() and (tmp_path / "l.truth.toml").exists()
    assert out.read_text().splitlines()[3] == "time,camera,point,horizontal,vertical"
    r = CliRunner().invoke(main, ["synth-impact", str(LAUNCH), "-o", str(out)])
    assert r.exit_code == 2 and "--overwrite" in r.output
    kin = tmp_path / "l.impact.toml"
    r = CliRunner().invoke(main, ["identify", str(out), "-o", str(kin), "--figures", str(tmp_path / "fig")])
    assert r.exit_code == 0, r.output
    assert "camera 1: impact at t =" in r.output and "residuals: rms 0." in r.output
    assert (tmp_path / "fig" / "l_sync.png").exists() and (tmp_path / "fig" / "l_fit.png").exists()
    from dembox.calibration.kinematics import read_kinematics
    k = read_kinematics(kin)
    truth = read_kinematics(tmp_path / "l.truth.toml")
    assert np.allclose(k.velocity_after, truth.velocity_after, atol=0.03)
    assert k.fit["rms_m"] < 3e-4


def test_synth_impact_refuses_scenes_it_cannot_film(tmp_path):
    doc = base_scenario(duration=0.05)
    doc["bodies"] = [{"shape": "brick", "material": "brick", "position": [0.0, 0.5, 0.0]}]
    add_pair(doc, "brick", "forex", BRICK_SUPPORT)
    doc["supports"] = [{"name": "floor", "type": "rectangle", "material": "forex", "origin": [-1, 0, -1],
                        "u": [2, 0, 0], "v": [0, 0, 2], "radius": 0.001}]
    import tomli_w
    p = tmp_path / "s.toml"
    p.write_text(tomli_w.dumps(doc))
    with pytest.raises(InputError) as e:
        synth_impact(p)
    assert e.value.key == "simulation.duration" and "no contact" in e.value.found
    doc["bodies"].append(dict(doc["bodies"][0], position=[0.1, 0.5, 0.0]))
    add_pair(doc, "brick", "brick", BRICK_SUPPORT)
    p.write_text(tomli_w.dumps(doc))
    with pytest.raises(InputError) as e:
        synth_impact(p)
    assert e.value.key == "bodies" and "2 bodies" in e.value.found
