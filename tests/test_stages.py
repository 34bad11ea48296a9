"""Stages: sequencing, until rest, per-stage overrides, gravity, support removal,
resume across a stage boundary, packing reuse, and every refusal of the new keys."""
from __future__ import annotations

import copy
import io
import json
import math

import numpy as np
import pytest

from conftest import BRICK, add_pair, base_scenario, floor, scenario
from dembox.run import Progress, run_scenario
from dembox.scenario import ScenarioError
from dembox.store import read_run

SOFT = dict(kn=1.0e4, en2=0.2, kt_kn=0.4, mu=0.8)   # soft contacts: a large dt keeps the tests fast
H = BRICK[1] / 2                                     # half height of a brick in the identity orientation (y up)
REST_Y = H + 0.001                                   # resting on the floor (its surface is at y = its radius)


def staged_doc(stages, law=SOFT, snapshot=2.0e-3) -> dict:
    doc = base_scenario()
    del doc["simulation"]["duration"]
    doc["output"]["snapshot_every"] = snapshot
    doc["output"]["checkpoint_every"] = 0.02
    doc["bodies"] = [{"name": "b", "shape": "brick", "material": "brick",
                      "position": [0.0, REST_Y + 0.0005, 0.0]}]
    add_pair(doc, "brick", "forex", law)
    floor(doc)
    doc["stages"] = stages
    return doc


def run(doc, tmp_path, name="run.h5", **kw):
    sc = scenario(doc)
    res = run_scenario(sc, tmp_path / name, quiet=True, overwrite=True, **kw)
    return sc, res


def final(path):
    with read_run(path) as r:
        snaps = r.series("snapshots")
        stages = r.series("stages")
        attrs = dict(r.attrs)
        ck = r.load_checkpoint()
    return snaps, stages, attrs, ck


# ----------------------------------------------------------------------------- sequencing
def test_duration_then_until_rest(tmp_path):
    doc = staged_doc([{"name": "drop", "duration": 0.01},
                      {"name": "settle", "until": "rest", "max_duration": 1.0, "rest_time": 0.02}])
    sc, res = run(doc, tmp_path)
    assert res.status == "complete"
    snaps, stages, attrs, _ = final(tmp_path / "run.h5")
    dt = sc_dt(tmp_path)
    assert list(stages["index"]) == [0, 1]
    assert stages["start_step"][0] == 0
    assert stages["end_step"][0] == math.ceil(0.01 / dt - 1e-9)
    assert stages["start_step"][1] == stages["end_step"][0]
    assert list(stages["reason"]) == [0, 1]                    # duration, rest
    assert stages["end_time"][1] < 0.5                         # came to rest well before the cap
    assert stages["end_time"][1] - stages["end_time"][0] >= 0.02 - 1e-12
    assert stages["kinetic_energy"][1] < 1e-6
    log = json.loads(attrs["stages"])
    assert [r["name"] for r in log] == ["drop", "settle"] and log[1]["reason"] == "rest"
    assert attrs["total_steps"] == res.steps == stages["end_step"][1]
    assert attrs["stage_warnings"] == ""
    assert abs(snaps["position"][-1, 0, 1] - REST_Y) < 2e-4    # lying on the floor


def sc_dt(tmp_path):
    with read_run(tmp_path / "run.h5") as r:
        return float(r.attrs["dt"])


def test_until_rest_capped_by_max_duration_is_reported(tmp_path):
    doc = staged_doc([{"name": "fall", "until": "rest", "max_duration": 0.02}])
    doc["bodies"][0]["position"] = [0.0, 0.5, 0.0]             # still falling at the cap
    err = io.StringIO()
    sc = scenario(doc)
    res = run_scenario(sc, tmp_path / "run.h5", quiet=True, stream=err)
    assert res.status == "complete"
    _, stages, attrs, _ = final(tmp_path / "run.h5")
    assert list(stages["reason"]) == [2]
    assert "max_duration" in err.getvalue() and "'fall'" in err.getvalue()
    assert "without coming to rest" in attrs["stage_warnings"]


def test_progress_shows_the_kinetic_energy_against_the_rest_threshold(tmp_path, monkeypatch):
    """A duration stage shows an ETA; an until-rest stage, whose end cannot be foreseen, the
    kinetic energy of its last snapshot against the threshold instead (here the free fall's
    m (g t)^2 / 2, which the stage log records too)."""
    doc = staged_doc([{"name": "hold", "duration": 0.004},
                      {"name": "fall", "until": "rest", "max_duration": 0.02, "rest_kinetic_energy": 1e-7}])
    doc["bodies"][0]["position"] = [0.0, 0.5, 0.0]
    err = io.StringIO()
    monkeypatch.setattr(Progress, "interval", 0.0)                    # a line at every snapshot
    res = run_scenario(scenario(doc), tmp_path / "run.h5", quiet=False, stream=err)
    assert res.status == "complete"
    _, stages, _, _ = final(tmp_path / "run.h5")
    lines = [ln for ln in err.getvalue().replace("\r", "\n").splitlines() if ln.startswith(" [")]
    assert any(ln.startswith(" [hold]") and "ETA" in ln for ln in lines)
    fall = [ln for ln in lines if ln.startswith(" [fall]") and "kinetic" in ln]
    assert fall and not any("ETA" in ln for ln in fall)
    assert "rest below 1e-07 J" in fall[-1]
    with read_run(tmp_path / "run.h5") as r:
        energy = r.series("energy")
    for ln in fall:
        t = float(ln.split("t =")[1].split()[0])
        ke = float(ln.split("kinetic")[1].split("J")[0])
        row = int(np.argmin(np.abs(energy["time"] - t)))
        assert abs(energy["time"][row] - t) <= 5e-5                      # t printed to 0.1 ms
        # the snapshot's kinetic energy, printed to 3 digits
        kinetic = energy["kinetic_translational"][row] + energy["kinetic_rotational"][row]
        assert ke == pytest.approx(kinetic, rel=5e-3)
        assert 0.0 < ke < stages["kinetic_energy"][1]                    # falling faster and faster


def test_override_valid_in_its_stage_only(tmp_path):
    """Gravity tilted by 30 degrees: with mu = 0 the brick slides, with mu = 0.8 it stops."""
    g = 9.81
    tilt = [g * math.sin(math.radians(30)), -g * math.cos(math.radians(30)), 0.0]
    doc = staged_doc([
        {"name": "slide", "duration": 0.04, "gravity": tilt,
         "interactions": [{"pair": ["brick", "forex"], "mu": 0.0}]},
        {"name": "stop", "duration": 0.2, "gravity": tilt}])
    doc["bodies"][0]["position"] = [0.0, REST_Y, 0.0]          # touching the floor
    sc, res = run(doc, tmp_path)
    snaps, stages, _, _ = final(tmp_path / "run.h5")
    t = snaps["time"]
    vx = snaps["velocity"][:, 0, 0]
    end1 = stages["end_time"][0]
    i1 = int(np.argmin(abs(t - end1)))
    # stage 1: frictionless, a = g sin 30 along x
    assert vx[i1] == pytest.approx(g * 0.5 * end1, rel=0.1)
    # stage 2: Coulomb friction mu = 0.8 > tan 30: decelerates at g (mu cos - sin) and stops
    assert vx[-1] == pytest.approx(0.0, abs=1e-3)
    x_stop = snaps["position"][-1, 0, 0]
    assert np.all(np.abs(snaps["position"][t > end1 + 0.15, 0, 0] - x_stop) < 1e-4)
    decel = g * (0.8 * math.cos(math.radians(30)) - 0.5)
    assert x_stop - snaps["position"][i1, 0, 0] == pytest.approx(vx[i1] ** 2 / (2 * decel), rel=0.15)
    # the stored model keeps simulation.gravity, not the first stage's
    with read_run(tmp_path / "run.h5") as r:
        np.testing.assert_array_equal(r.model["time_step"]["gravity"], doc["simulation"]["gravity"])


def gate_doc():
    doc = staged_doc([{"name": "held", "duration": 0.03},
                      {"name": "open", "duration": 0.15, "remove": ["gate"]}])
    doc["bodies"][0]["position"] = [0.0, 0.03 + H + 0.0005, 0.0]
    doc["supports"].append({"name": "gate", "type": "box", "material": "forex", "size": [0.1, 0.01, 0.1],
                            "position": [0.0, 0.025, 0.0], "radius": 0.001})   # top face at y = 0.03
    return doc


def test_removed_gate_lets_the_brick_fall(tmp_path):
    sc, res = run(gate_doc(), tmp_path)
    snaps, stages, _, ck = final(tmp_path / "run.h5")
    t = snaps["time"]
    y = snaps["position"][:, 0, 1]
    end1 = stages["end_time"][0]
    held = y[t <= end1]
    assert np.all(np.abs(held - (0.03 + H)) < 1e-3)           # resting on the gate
    assert y[-1] == pytest.approx(REST_Y, abs=5e-4)            # fell onto the floor
    assert list(ck["active"]) == [1, 1, 0]                     # body, floor, gate (removed)


# ----------------------------------------------------------------------------- resume
def two_stage_doc():
    doc = gate_doc()
    doc["stages"][0]["interactions"] = [{"pair": ["brick", "forex"], "mu": 0.1, "en2": 0.5}]
    doc["stages"][1]["duration"] = 0.06
    doc["bodies"][0]["velocity"] = [0.05, 0.0, 0.02]
    doc["bodies"][0]["orientation_deg"] = [3.0, 0.0, 2.0]
    return doc


@pytest.mark.parametrize("offset", [-3, 0, 7])
def test_resume_across_a_stage_boundary_is_bit_identical(tmp_path, offset):
    from test_run import assert_identical, everything

    sc = scenario(two_stage_doc())
    whole = run_scenario(sc, tmp_path / "whole.h5", quiet=True)
    with read_run(tmp_path / "whole.h5") as r:
        boundary = int(r.series("stages")["end_step"][0])
    part = run_scenario(sc, tmp_path / "part.h5", quiet=True, stop_after_steps=boundary + offset)
    assert part.status == "interrupted"
    with read_run(tmp_path / "part.h5") as r:
        ck = r.load_checkpoint()
    assert int(ck["stage_index"]) == (0 if offset < 0 else 1)
    resumed = run_scenario(sc, tmp_path / "part.h5", quiet=True, resume=True)
    assert resumed.status == "complete" and resumed.steps == whole.steps
    a, sa = everything(tmp_path / "whole.h5")
    b, sb = everything(tmp_path / "part.h5")
    assert sa == sb == "complete"
    assert_identical(a, b)


def test_without_stages_the_run_is_one_stage(tmp_path):
    doc = base_scenario(duration=0.01)
    doc["bodies"] = [{"shape": "brick", "material": "brick", "position": [0.0, 0.05, 0.0]}]
    add_pair(doc, "brick", "forex", SOFT)
    floor(doc)
    sc = scenario(doc)
    assert sc.stages == () and len(sc.run_stages()) == 1
    res = run_scenario(sc, tmp_path / "run.h5", quiet=True)
    _, stages, attrs, _ = final(tmp_path / "run.h5")
    assert list(stages["end_step"]) == [res.steps] and list(stages["reason"]) == [0]
    assert attrs["stage_names"] == "run"


# ----------------------------------------------------------------------------- packings
def packing_doc(tmp_path, seed=3):
    doc = staged_doc([
        {"name": "fill", "duration": 0.02, "save_state": str(tmp_path / "packings" / "p.h5"),
         "interactions": [{"pair": ["brick", "brick"], "mu": 0.1}]},
        {"name": "release", "duration": 0.02, "remove": ["box.gate"]}])
    doc["bodies"] = []
    del doc["bodies"]
    add_pair(doc, "brick", "brick", SOFT)
    doc["supports"].append({"name": "box", "type": "box", "material": "forex", "size": [0.1, 0.06, 0.05],
                            "walls": ["gate", "left", "right", "base", "lid"], "wall_thickness": 0.006,
                            "radius": 0.001, "position": [0.0, 0.06, 0.0], "orientation_deg": [90, 0, 90]})
    doc["fills"] = [{"type": "random", "container": "box", "shape": "brick", "material": "brick",
                     "count": 4, "bottom": "gate", "seed": seed}]
    return doc


def test_packing_is_saved_then_reused_and_a_changed_seed_is_not(tmp_path):
    from test_run import everything

    doc = packing_doc(tmp_path)
    err1, err2, err3 = io.StringIO(), io.StringIO(), io.StringIO()
    first = run_scenario(scenario(doc), tmp_path / "a.h5", quiet=True, stream=err1)
    assert "saved packing" in err1.getvalue() and "reused" not in err1.getvalue()
    assert (tmp_path / "packings" / "p.h5").exists()
    again = run_scenario(scenario(doc), tmp_path / "b.h5", quiet=True, stream=err2)
    assert "reused packing" in err2.getvalue() and str(tmp_path / "packings" / "p.h5") in err2.getvalue()
    assert again.steps == first.steps
    a, _ = everything(tmp_path / "a.h5")
    b, _ = everything(tmp_path / "b.h5")
    # the reused run starts at the end of the fill: its final state is the same, bit for bit
    for k in a:
        if k.startswith("checkpoint/"):
            assert a[k].tobytes() == b[k].tobytes(), k
    # and its series are the tail of the first run's, from the end of the fill on
    for k in b:
        if k.split("/")[0] in ("snapshots", "energy", "contacts"):
            assert a[k][-len(b[k]):].tobytes() == b[k].tobytes(), k
    assert b["snapshots/time"][0] == pytest.approx(0.02)
    with read_run(tmp_path / "b.h5") as r, read_run(tmp_path / "a.h5") as r0:
        assert r.attrs["reused_packing"] == str(tmp_path / "packings" / "p.h5")
        assert list(r.series("stages")["index"]) == [0, 1]
        assert r.attrs["stages"] == r0.attrs["stages"]
        fill_attrs = {k: v for k, v in r0.attrs.items() if k.startswith("fill_fill0_")}
        assert "fill_fill0_bulk_density" in fill_attrs and fill_attrs["fill_fill0_stage"] == "fill"
        assert {k: r.attrs[k] for k in fill_attrs} == fill_attrs
    changed = packing_doc(tmp_path, seed=4)
    run_scenario(scenario(changed), tmp_path / "c.h5", quiet=True, stream=err3)
    assert "reused" not in err3.getvalue() and "holds no state" in err3.getvalue()
    from dembox.stages import packing_keys
    assert len(packing_keys(tmp_path / "packings" / "p.h5")) == 2


def test_packing_key_ignores_output_and_later_stages(tmp_path):
    from dembox.model import build_model
    from dembox.stages import packing_key

    doc = packing_doc(tmp_path)
    sc = scenario(doc)
    key = packing_key(sc, build_model(sc), 0)
    other = copy.deepcopy(doc)
    other["output"]["file"] = "elsewhere.h5"
    other["title"] = "another title"
    other["stages"][1]["duration"] = 0.5
    other["stages"][0]["save_state"] = "other.h5"
    sc2 = scenario(other)
    assert packing_key(sc2, build_model(sc2), 0) == key
    for mutate in (lambda d: d["stages"][0]["interactions"][0].update(mu=0.2),
                   lambda d: d["fills"][0].update(count=5),
                   lambda d: d["shapes"]["brick"].update(radius=0.0011),
                   lambda d: d["materials"]["brick"].update(density=1600.0),
                   lambda d: d["simulation"].update(seed=9)):
        d = copy.deepcopy(doc)
        mutate(d)
        s = scenario(d)
        assert packing_key(s, build_model(s), 0) != key


def test_a_packing_settled_by_another_revision_of_the_model_is_not_reused(tmp_path, monkeypatch):
    """The key holds dembox.PHYSICS_VERSION: a packing saved before a change of the
    engine's results is not loaded by the new engine (it would not settle the same)."""
    from dembox import stages
    from dembox.model import build_model

    sc = scenario(packing_doc(tmp_path))
    model = build_model(sc)
    key = stages.packing_key(sc, model, 0)
    monkeypatch.setattr(stages, "PHYSICS_VERSION", stages.PHYSICS_VERSION + 1)
    assert stages.packing_key(sc, model, 0) != key


# ----------------------------------------------------------------------------- refusals
def refuse(doc, key, *fragments):
    with pytest.raises(ScenarioError) as info:
        scenario(doc)
    e = info.value
    assert e.key == key, str(e)
    for f in fragments:
        assert f in str(e), str(e)
    return e


def good_stages():
    return staged_doc([{"name": "a", "duration": 0.01},
                       {"name": "b", "until": "rest", "max_duration": 1.0}])


@pytest.mark.parametrize("mutate,key,fragments", [
    (lambda d: d["stages"][0].pop("name"), "stages[0].name", ("missing",)),
    (lambda d: d["stages"][1].update(name="a"), "stages[1].name", ("unique",)),
    (lambda d: d["stages"][0].pop("duration"), "stages[0].duration", ('until = "rest"',)),
    (lambda d: d["stages"][0].update(duration=-1.0), "stages[0].duration", ("positive",)),
    (lambda d: d["stages"][0].update(duration="1"), "stages[0].duration", ("a string",)),
    (lambda d: d["stages"][0].update(until="rest"), "stages[0].until", ("not both",)),
    (lambda d: d["stages"][1].update(until="calm"), "stages[1].until", ('"rest"', '"calm"')),
    (lambda d: d["stages"][1].pop("max_duration"), "stages[1].max_duration", ("missing",)),
    (lambda d: d["stages"][1].update(max_duration=0.0), "stages[1].max_duration", ()),
    (lambda d: d["stages"][0].update(max_duration=1.0), "stages[0].max_duration", ("until",)),
    (lambda d: d["stages"][0].update(rest_time=1.0), "stages[0].rest_time", ("until",)),
    (lambda d: d["stages"][1].update(rest_kinetic_energy=0.0), "stages[1].rest_kinetic_energy", ("J",)),
    (lambda d: d["stages"][1].update(rest_time=-0.1), "stages[1].rest_time", (">= 0",)),
    (lambda d: d["stages"][0].update(gravity=[0.0, -9.81]), "stages[0].gravity", ("3",)),
    (lambda d: d["stages"][0].update(durashun=1.0), "stages[0].durashun", ("did you mean 'duration'",)),
    (lambda d: d["stages"][0].update(remove="floor"), "stages[0].remove", ("array",)),
    (lambda d: d["stages"][0].update(remove=["flor"]), "stages[0].remove[0]", ("did you mean 'floor'",)),
    (lambda d: d["stages"][0].update(remove=["floor", "floor"]), "stages[0].remove[1]", ("once",)),
    (lambda d: (d["stages"][0].update(remove=["floor"]), d["stages"][1].update(remove=["floor"])),
     "stages[1].remove[0]", ("stages[0] removes it",)),
    (lambda d: d["stages"][0].update(remove=["wall.*"]), "stages[0].remove[0]", ("pattern",)),
    (lambda d: d["stages"][0].update(save_state=""), "stages[0].save_state", ("non-empty",)),
    (lambda d: d["stages"][0].update(interactions=[{"pair": ["brick", "brick"], "mu": 0.1}]),
     "stages[0].interactions[0].pair", ("[[interactions]]",)),
    (lambda d: d["stages"][0].update(interactions=[{"pair": ["brick", "forex"]}]),
     "stages[0].interactions[0]", ("at least one",)),
    (lambda d: d["stages"][0].update(interactions=[{"pair": ["brick", "forex"], "en2": 1.5}]),
     "stages[0].interactions[0].en2", ("(0, 1]",)),
    (lambda d: d["stages"][0].update(interactions=[{"pair": ["brick", "forex"], "mu": -1}]),
     "stages[0].interactions[0].mu", (">= 0",)),
    (lambda d: d["stages"][0].update(interactions=[{"pair": ["brick", "forex"], "kn": 0}]),
     "stages[0].interactions[0].kn", ("positive",)),
    (lambda d: d["stages"][0].update(interactions=[{"pair": ["brick", "forex"], "kt_kn": -1}]),
     "stages[0].interactions[0].kt_kn", (">= 0",)),
    (lambda d: d["stages"][0].update(interactions=[{"pair": ["brick", "forex"], "mu": 0.1},
                                                   {"pair": ["forex", "brick"], "mu": 0.2}]),
     "stages[0].interactions[1].pair", ("already overridden",)),
    (lambda d: d["stages"][0].update(interactions=[{"pair": ["brick", "rock"], "mu": 0.1}]),
     "stages[0].interactions[0].pair", ("'rock'",)),
    (lambda d: d["stages"][0].update(interactions=[{"pair": ["brick", "forex"], "muu": 0.1}]),
     "stages[0].interactions[0].muu", ("did you mean 'mu'",)),
    (lambda d: d["simulation"].update(duration=1.0), "simulation.duration", ("[[stages]]",)),
    (lambda d: d.update(stages=[]), "stages", ("at least one",)),
    (lambda d: d.update(stages={"name": "a"}), "stages", ("array of tables",)),
])
def test_bad_stage_keys_are_refused(mutate, key, fragments):
    d = good_stages()
    mutate(d)
    refuse(d, key, *fragments)


def test_stage_glob_removes_every_matching_support():
    d = good_stages()
    d["supports"].append({"name": "wall.a", "type": "box", "material": "forex", "size": [0.1, 0.01, 0.1],
                          "position": [0.0, 1.0, 0.0], "radius": 0.001})
    d["supports"].append({"name": "wall.b", "type": "box", "material": "forex", "size": [0.1, 0.01, 0.1],
                          "position": [0.0, 2.0, 0.0], "radius": 0.001})
    d["stages"][1]["remove"] = ["wall.*"]
    sc = scenario(d)
    assert sc.stages[1].remove == ("wall.a", "wall.b")
    assert sc.simulation.duration == pytest.approx(1.01)
    assert sc.stages[1].rest_kinetic_energy == pytest.approx(1e-6)
    assert sc.stages[0].interactions == sc.interactions


def test_stage_override_keeps_other_values():
    d = good_stages()
    d["stages"][0]["interactions"] = [{"pair": ["forex", "brick"], "mu": 0.0}]
    sc = scenario(d)
    it = sc.stages[0].interactions[0]
    assert (it.kn, it.en2, it.kt_kn, it.mu) == (SOFT["kn"], SOFT["en2"], SOFT["kt_kn"], 0.0)
    assert sc.stages[0].overridden == (("brick", "forex"),)
    assert sc.stages[1].interactions[0].mu == SOFT["mu"]


def test_stage_report_lists_what_each_stage_does():
    from dembox.stages import stage_report

    d = good_stages()
    d["stages"][0].update(remove=["floor"], gravity=[1.0, -9.0, 0.0], save_state="p.h5",
                          interactions=[{"pair": ["brick", "forex"], "mu": 0.0}])
    lines = stage_report(scenario(d))
    assert lines[0].startswith("stages: 2")
    assert "removes floor" in lines[1] and "mu = 0" in lines[1] and "saves its end state to p.h5" in lines[1]
    assert "until rest" in lines[2] and "at most 1 s" in lines[2]


def test_a_numeric_dt_above_a_stiffer_stage_is_refused(tmp_path):
    from dembox.run import RunError

    d = good_stages()
    d["simulation"]["dt"] = 4.0e-5          # fine for kn = 1e4
    d["stages"][0]["interactions"] = [{"pair": ["brick", "forex"], "kn": 1.0e6}]
    with pytest.raises(RunError) as info:
        run_scenario(scenario(d), tmp_path / "x.h5", quiet=True)
    assert "stage 'a'" in str(info.value) and not (tmp_path / "x.h5").exists()
    d["simulation"]["dt"] = "auto"          # auto: the stiffest stage sets the step
    import dataclasses

    from dembox.model import build_model
    from dembox.stages import plan_stages
    sc = scenario(d)
    model = build_model(sc)
    ts = model.time_step
    soft = copy.deepcopy(d)
    soft["stages"][0].pop("interactions")
    dt0 = build_model(scenario(soft)).time_step.dt
    assert ts.dt < dt0 / 5 and ts.detail.startswith("stage 'a': ")
    # decided once, from every stage: planning the stages reads it and changes nothing
    plan = plan_stages(sc, model)
    assert model.time_step is ts and plan[0].steps == math.ceil(0.01 / ts.dt - 1e-9)
    with pytest.raises(dataclasses.FrozenInstanceError):
        ts.dt = dt0


def test_cli_check_accepts_the_staged_scenarios():
    from pathlib import Path

    from click.testing import CliRunner

    from dembox.cli import main

    repo = Path(__file__).resolve().parents[1]
    for name in ("small_random.toml", "small_ordered_bevel.toml"):
        r = CliRunner().invoke(main, ["check", str(repo / "scenarios" / name)])
        assert r.exit_code == 0, r.output
        assert "supports" in r.output and "release_box.gate" in r.output
        assert "initial overlaps: none" in r.output          # fills place bodies apart


def test_concurrent_packing_saves_lose_nothing(tmp_path):
    """Eight writers saving different packings into one file at once (as the runs of a
    sweep may): every packing is there afterwards, and no temporary file is left."""
    import threading

    from dembox.stages import load_packing, save_packing
    path = tmp_path / "packings" / "shared.h5"
    ck = {"pos": np.arange(12.0).reshape(4, 3), "step": 7, "time": 0.5, "name": "x", "flag": True}

    def save(k):
        save_packing(path, f"key{k}", dict(ck, step=k), {"note": f"writer {k}"})

    threads = [threading.Thread(target=save, args=(k,)) for k in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for k in range(8):
        got = load_packing(path, f"key{k}")
        assert got is not None, k
        checkpoint, meta = got
        assert checkpoint["step"] == k and np.array_equal(checkpoint["pos"], ck["pos"])
    assert not list(path.parent.glob("*.tmp"))
