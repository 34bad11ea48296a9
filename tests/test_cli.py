"""`dembox check` and `dembox info` through click's CliRunner."""
from __future__ import annotations

from pathlib import Path

import pytest
from click.testing import CliRunner

from dembox.cli import main
from dembox.fills import fill_report
from dembox.scenario import load_scenario
from dembox.stages import stage_report

REPO = Path(__file__).resolve().parents[1]


def test_check_prints_the_fill_and_stage_reports():
    path = REPO / "scenarios" / "small_ordered_bevel.toml"
    r = CliRunner().invoke(main, ["check", str(path)])
    assert r.exit_code == 0, r.output
    sc = load_scenario(path)
    for line in fill_report(sc) + stage_report(sc):
        assert line in r.output.splitlines()
    assert "bulk density as placed" in r.output and "stages: " in r.output
    # the bodies of a fill are summarised; --all-bodies lists them all
    n = sc.fills[0].count
    assert f"and {n - 3} more bodies of fill '{sc.fills[0].name}'" in r.output
    assert f"[{n - 1}] {sc.fills[0].name}[{n - 1}]" not in r.output
    r = CliRunner().invoke(main, ["check", str(path), "--all-bodies"])
    assert r.exit_code == 0 and f"[{n - 1}] {sc.fills[0].name}[{n - 1}]" in r.output
    assert "more bodies of fill" not in r.output


def test_check_without_fills_or_stages_prints_no_report():
    r = CliRunner().invoke(main, ["check", str(REPO / "scenarios" / "brick_drop.toml")])
    assert r.exit_code == 0, r.output
    assert "fill '" not in r.output and "stages: " not in r.output
    assert "critical time step" in r.output


def _staged_run(tmp_path):
    import sys
    sys.path.insert(0, str(Path(__file__).parent))
    from test_stages import run, staged_doc
    doc = staged_doc([{"name": "drop", "duration": 0.05},
                      {"name": "heavy", "duration": 0.05, "gravity": [0.0, -30.0, 0.0],
                       "interactions": [{"pair": ["brick", "forex"], "kn": 3.0e4}]},
                      {"name": "same", "duration": 0.03, "gravity": [0.0, -30.0, 0.0],
                       "interactions": [{"pair": ["brick", "forex"], "kn": 3.0e4}]}])
    doc["bodies"][0]["position"] = [0.0, 0.05, 0.0]       # falls 4 cm, bounces, settles
    sc, res = run(doc, tmp_path)
    assert res.status == "complete"
    return tmp_path / "run.h5"


def test_info_closes_the_budget_from_the_last_stage_that_changed_gravity(tmp_path):
    """Stage 'heavy' triples gravity and stiffens the contact: the potential energy of the
    same position jumps, so the budget closes against the reference taken at its start
    (recorded in /energy_reference), not against t = 0; stage 'same' changes nothing."""
    import json

    import numpy as np

    from dembox.analysis.energy import energy_closure, final_closure
    from dembox.store import read_run

    path = _staged_run(tmp_path)
    with read_run(path) as r:
        ref = r.series("energy_reference")
        snaps = r.series("snapshots")
        e = r.series("energy")
        st = r.series("stages")
        mass = float(r.model["bodies"]["mass"][0])
        c = energy_closure(r)
        fc = final_closure(r)
    boundary = int(st["end_step"][0])
    assert list(ref["stage"]) == [0, 1]                         # 'same' takes no new reference
    assert list(ref["step"]) == [0, boundary] and list(ref["first_row_step"]) == [0, boundary + 1]
    i = int(np.argmin(abs(snaps["time"] - ref["time"][1])))
    pos = snaps["position"][i, 0]
    assert ref["potential"][1] == pytest.approx(-mass * (pos @ np.array([0.0, -30.0, 0.0])), rel=1e-12)
    assert e["potential"][i] == pytest.approx(-mass * (pos @ np.array([0.0, -9.81, 0.0])), rel=1e-12)
    assert c["source"] == "energy_reference"
    assert np.all(c["segment"][snaps["time"] <= ref["time"][1] + 1e-12] == 0)
    assert np.all(c["segment"][snaps["time"] > ref["time"][1] + 1e-12] == 1)
    naive = e["total"][-1] - e["total"][0]
    assert abs(naive) > 1e-3                                    # against t = 0 the budget is far off
    assert abs(fc["error"]) < 2e-3 * fc["energy_scale"]         # against the reference it closes
    assert np.all(np.abs(c["closure_error"]) < 2e-3 * np.maximum(c["energy_scale"], 1e-300) + 1e-15)
    r = CliRunner().invoke(main, ["info", str(path), "--json"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.output)["energy_closure"]
    assert out["error_J"] == fc["error"] and out["segments"] == 2 and out["reference_time_s"] == ref["time"][1]
    r = CliRunner().invoke(main, ["info", str(path)])
    assert "since the reference at t = 0.05 s" in r.output


def test_info_on_a_run_file_without_energy_references(tmp_path):
    """Older run files have no /energy_reference: the last segment then closes against the
    checkpoint's reference, which is exact."""
    import shutil

    import h5py

    from dembox.analysis.energy import final_closure
    from dembox.store import read_run

    path = _staged_run(tmp_path)
    with read_run(path) as r:
        exact = final_closure(r)
    old = tmp_path / "old.h5"
    shutil.copyfile(path, old)
    with h5py.File(old, "a") as f:
        del f["energy_reference"]
    with read_run(old) as r:
        fc = final_closure(r)
    assert fc["source"] == "checkpoint+rows"
    assert fc["error"] == exact["error"]
    r = CliRunner().invoke(main, ["info", str(old)])
    assert r.exit_code == 0 and "older run file" in r.output


def test_a_run_reusing_a_packing_records_the_same_energy_references(tmp_path, monkeypatch):
    """The reference in force when a saved packing is loaded is recorded again, so that the
    budget of a run that reuses the packing closes exactly as that of the run that made it."""
    import numpy as np

    from dembox.analysis.energy import final_closure
    from dembox.store import read_run
    from test_stages import run, staged_doc

    monkeypatch.chdir(tmp_path)
    doc = staged_doc([{"name": "drop", "duration": 0.03, "save_state": "pack.h5"},
                      {"name": "heavy", "duration": 0.03, "gravity": [0.0, -30.0, 0.0]}])
    doc["bodies"][0]["position"] = [0.0, 0.05, 0.0]
    run(doc, tmp_path, "first.h5")
    run(doc, tmp_path, "second.h5")
    with read_run(tmp_path / "first.h5") as a, read_run(tmp_path / "second.h5") as b:
        assert "reused_packing" in b.attrs and "reused_packing" not in a.attrs
        ra, rb = a.series("energy_reference"), b.series("energy_reference")
        for k in ("step", "stage", "total", "potential"):
            assert np.array_equal(ra[k], rb[k]), k
        assert list(rb["first_row_step"]) == [int(b.series("stages")["end_step"][0]),
                                              int(b.series("stages")["end_step"][0]) + 1]
        assert final_closure(a)["error"] == final_closure(b)["error"]
