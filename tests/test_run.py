"""The run command end to end: output file, resume bit for bit, interruption, bad input."""
from __future__ import annotations

import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import tomli_w
from click.testing import CliRunner

from conftest import BRICK_SUPPORT, add_pair, base_scenario, floor, write_scenario
from dembox.cli import main
from dembox.run import run_scenario
from dembox.scenario import load_scenario
from dembox.store import read_run

REPO = Path(__file__).resolve().parents[1]
DEMBOX = [sys.executable, "-m", "dembox"]


def drop_doc(duration=0.15):
    doc = base_scenario(duration=duration)
    doc["output"]["checkpoint_every"] = 0.02
    doc["bodies"] = [{"shape": "brick", "material": "brick", "position": [0.0, 0.05, 0.0],
                      "orientation_deg": [20.0, 0.0, 30.0], "velocity": [0.3, 0.0, 0.0],
                      "angular_velocity": [0.0, 0.0, 5.0]}]
    add_pair(doc, "brick", "forex", BRICK_SUPPORT)
    floor(doc)
    return doc


def everything(path):
    """All series and the checkpoint of a run file, as arrays."""
    with read_run(path) as run:
        out = {f"{g}/{k}": v for g in run.series_groups for k, v in run.series(g).items()}
        out.update({f"checkpoint/{k}": np.asarray(v) for k, v in run.load_checkpoint().items()})
        status = run.status
    return out, status


def assert_identical(a, b):
    assert sorted(a) == sorted(b)
    for k in a:
        assert a[k].shape == b[k].shape, k
        assert a[k].tobytes() == b[k].tobytes(), k      # bit for bit


# 9 ----------------------------------------------------------------------- resume
def test_interrupted_then_resumed_run_is_bit_identical(tmp_path):
    sc_path = write_scenario(drop_doc(), tmp_path / "drop.toml")
    sc = load_scenario(sc_path)
    whole = run_scenario(sc, tmp_path / "whole.h5", quiet=True)
    assert whole.status == "complete"
    part = run_scenario(sc, tmp_path / "part.h5", quiet=True, stop_after_steps=whole.steps // 2 + 37)
    assert part.status == "interrupted"
    _, status = everything(tmp_path / "part.h5")
    assert status == "interrupted"
    with read_run(tmp_path / "part.h5") as run:
        wall_part = float(run.attrs["wall_time"])
    assert 0.0 < wall_part
    t0 = time.perf_counter()
    resumed = run_scenario(sc, tmp_path / "part.h5", quiet=True, resume=True)
    session = time.perf_counter() - t0
    assert resumed.status == "complete"
    a, sa = everything(tmp_path / "whole.h5")
    b, sb = everything(tmp_path / "part.h5")
    assert sa == sb == "complete"
    assert_identical(a, b)
    # the file's wall time adds the sessions up: the first one's, then this one's
    with read_run(tmp_path / "part.h5") as run:
        wall_total = float(run.attrs["wall_time"])
    assert wall_part + resumed.wall <= wall_total <= wall_part + session


def test_kill_9_leaves_a_resumable_file_with_the_same_result(tmp_path):
    doc = drop_doc(duration=0.6)
    doc["simulation"]["dt"] = 2.0e-6          # slow enough to be killed mid-run
    doc["output"]["checkpoint_every"] = 0.01
    sc_path = write_scenario(doc, tmp_path / "drop.toml")
    env = dict(os.environ, PYTHONPATH=str(REPO))
    ref = subprocess.run(DEMBOX + ["run", sc_path, "-o", str(tmp_path / "ref.h5"), "--quiet"],
                         env=env, capture_output=True, text=True, timeout=600)
    assert ref.returncode == 0, ref.stderr
    out = tmp_path / "killed.h5"
    proc = subprocess.Popen(DEMBOX + ["run", sc_path, "-o", str(out), "--quiet"], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline:          # wait for a few checkpoints, then kill without warning
        if out.exists():
            with read_run(out) as run:
                if run.checkpoint_attrs.get("step", 0) > 0:
                    break
        time.sleep(0.05)
    time.sleep(0.3)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    info = subprocess.run(DEMBOX + ["info", str(out)], env=env, capture_output=True, text=True)
    assert info.returncode == 0, info.stderr
    assert "running" in info.stdout            # killed: never marked complete
    res = subprocess.run(DEMBOX + ["run", sc_path, "-o", str(out), "--resume", "--quiet"],
                         env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    a, _ = everything(tmp_path / "ref.h5")
    b, _ = everything(out)
    assert_identical(a, b)


def test_resume_refuses_a_changed_scenario(tmp_path):
    doc = drop_doc()
    sc_path = write_scenario(doc, tmp_path / "drop.toml")
    run_scenario(load_scenario(sc_path), tmp_path / "x.h5", quiet=True, stop_after_steps=100)
    doc["interactions"][0]["mu"] = 0.5
    write_scenario(doc, tmp_path / "drop.toml")
    before = (tmp_path / "x.h5").read_bytes()
    r = CliRunner().invoke(main, ["run", sc_path, "-o", str(tmp_path / "x.h5"), "--resume", "--quiet"])
    assert r.exit_code == 2
    assert "changed" in r.output
    assert (tmp_path / "x.h5").read_bytes() == before


def test_resume_refuses_a_run_of_another_revision_of_the_model(tmp_path):
    """A run file records dembox.PHYSICS_VERSION; one written by another revision is
    not resumed (the two halves would come from two models): status 2, the reason,
    the file untouched.  dembox info shows the revision."""
    import h5py

    import dembox
    sc_path = write_scenario(drop_doc(), tmp_path / "drop.toml")
    out = tmp_path / "x.h5"
    run_scenario(load_scenario(sc_path), out, quiet=True, stop_after_steps=100)
    with read_run(out) as run:
        assert int(run.attrs["physics_version"]) == dembox.PHYSICS_VERSION
    r = CliRunner().invoke(main, ["info", str(out)])
    assert f"physics version {dembox.PHYSICS_VERSION}" in r.output, r.output
    with h5py.File(out, "r+") as f:
        f.attrs["physics_version"] = np.int64(dembox.PHYSICS_VERSION - 1)
    before = out.read_bytes()
    r = CliRunner().invoke(main, ["run", sc_path, "-o", str(out), "--resume", "--quiet"])
    assert r.exit_code == 2, r.output
    assert "another revision of the model" in r.output and f"physics version {dembox.PHYSICS_VERSION - 1}" in r.output
    assert out.read_bytes() == before


def _run_and_interrupt(sc_path, out, after):
    """`dembox run` in a subprocess, SIGINT `after` s once the run file exists:
    (exit status, stderr, seconds from the signal to the exit)."""
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen(DEMBOX + ["run", sc_path, "-o", str(out), "--quiet"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and not out.exists():
        time.sleep(0.05)
    time.sleep(after)
    sent = time.time()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    return proc.returncode, err, time.time() - sent


def test_sigint_writes_a_checkpoint_and_exits_cleanly(tmp_path):
    doc = drop_doc(duration=2.0)
    doc["simulation"]["dt"] = 2.0e-6
    sc_path = write_scenario(doc, tmp_path / "drop.toml")
    out = tmp_path / "int.h5"
    returncode, err, _ = _run_and_interrupt(sc_path, out, after=1.0)
    assert returncode == 130, err
    assert "--resume" in err
    with read_run(out) as run:
        assert run.status == "interrupted"
        assert run.checkpoint_attrs["step"] > 0
        assert run.rows("snapshots") >= 1


def test_sigint_between_sparse_snapshots_is_served_at_once_and_resumes_bit_identical(tmp_path):
    """With snapshots and checkpoints only at the start and the end (1.5 million steps apart,
    about 3 s of warm run time here), the interruption is not kept waiting for the next
    snapshot: the checkpoint is taken off the grid, and the resumed run ends bit-identical
    to an uninterrupted one. The grid has no interior point, so however fast the host,
    any interruption served before the end is off it (with a grid point at mid-run, a
    fast host used to reach it before the signal came)."""
    doc = drop_doc(duration=3.0)
    doc["simulation"]["dt"] = 2.0e-6
    doc["output"]["snapshot_every"] = 3.0
    doc["output"]["checkpoint_every"] = 3.0
    sc_path = write_scenario(doc, tmp_path / "drop.toml")
    out = tmp_path / "int.h5"
    returncode, err, waited = _run_and_interrupt(sc_path, out, after=0.5)
    assert returncode == 130, err
    with read_run(out) as run:
        step = run.checkpoint_attrs["step"]
    assert 0 < step < 1_500_000                           # off the snapshot grid {0, 1.5e6}
    # the off-grid step above is the property; the time bound is loose because on a cold
    # Numba cache the signal may arrive while the stepping kernels still compile
    assert waited < 90.0, waited
    r = subprocess.run(DEMBOX + ["run", sc_path, "-o", str(out), "--quiet", "--resume"],
                       env=dict(os.environ, PYTHONPATH=str(REPO)), capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    whole = run_scenario(load_scenario(sc_path), tmp_path / "whole.h5", quiet=True)
    assert_identical(everything(out)[0], everything(whole.path)[0])


# 10 --------------------------------------------------------------------- bad input
def _cli_refuses(tmp_path, doc, key, *fragments, args=()):
    out = tmp_path / "never.h5"
    doc["output"]["file"] = str(out)
    sc_path = write_scenario(doc, tmp_path / "bad.toml")
    r = CliRunner().invoke(main, ["run", sc_path, "--quiet", *args])
    assert r.exit_code == 2, r.output
    assert key in r.output
    for f in fragments:
        assert f in r.output
    assert not out.exists()
    assert not (tmp_path / "never.h5.tmp").exists()
    return r.output


@pytest.mark.parametrize("mutate,key,fragments", [
    (lambda d: d["interactions"][0].update(en2=1.5), "interactions[0].en2", ("(0, 1]", "1.5")),
    (lambda d: d["interactions"][0].update(en2=0.0), "interactions[0].en2", ("(0, 1]",)),
    (lambda d: d["interactions"][0].update(kn=-1.0), "interactions[0].kn", ("-1",)),
    (lambda d: d["interactions"][0].update(mu=-0.1), "interactions[0].mu", ()),
    (lambda d: d["interactions"][0].update(kt_kn=-0.1), "interactions[0].kt_kn", ()),
    (lambda d: d["materials"]["brick"].update(density=0.0), "materials.brick.density", ()),
    (lambda d: d["simulation"].update(dt=0.0), "simulation.dt", ()),
    (lambda d: d["simulation"].update(durration=1.0), "simulation.durration", ("did you mean 'duration'",)),
    (lambda d: d["bodies"][0].pop("orientation_deg") and d["bodies"][0].update(orientation=[1.0, 0.1, 0.0, 0.0]),
     "bodies[0].orientation", ("unit",)),
    (lambda d: d.update(interactions=[]), "interactions", ('"brick", "forex"',)),
    (lambda d: d["shapes"].update(bad={"type": "polyhedron", "radius": 0.001,
                                       "vertices": [[0, 0, 0], [1, 0, 0], [1, 1, 0.2], [0, 1, 0], [0.5, 0.5, 1]],
                                       "faces": [[0, 1, 2, 3], [0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]]}),
     "shapes.bad.faces", ("planar",)),
    (lambda d: d["shapes"].update(flat={"type": "polyhedron", "radius": 0.001,
                                        "vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]],
                                        "faces": [[0, 1, 2], [0, 1, 3], [1, 2, 3], [0, 2, 3], [0, 0, 1]]}),
     "shapes.flat.faces", ()),
])
def test_cli_refuses_bad_input_with_status_2_and_no_file(tmp_path, mutate, key, fragments):
    doc = drop_doc()
    mutate(doc)
    _cli_refuses(tmp_path, doc, key, *fragments)


def test_cli_refuses_a_dt_above_the_stable_limit(tmp_path):
    doc = drop_doc()
    doc["simulation"]["dt"] = 1.0e-3
    text = _cli_refuses(tmp_path, doc, "simulation.dt", "critical time step", "--allow-unstable-dt")
    assert "1.000e-03" in text


def test_bad_input_leaves_an_existing_output_untouched(tmp_path):
    out = tmp_path / "keep.h5"
    out.write_bytes(b"precious")
    doc = drop_doc()
    doc["interactions"][0]["en2"] = 2.0
    doc["output"]["file"] = str(out)
    sc_path = write_scenario(doc, tmp_path / "bad.toml")
    r = CliRunner().invoke(main, ["run", sc_path, "--quiet", "--overwrite"])
    assert r.exit_code == 2
    assert out.read_bytes() == b"precious"


def test_existing_output_is_not_overwritten_without_the_flag(tmp_path):
    out = tmp_path / "keep.h5"
    out.write_bytes(b"precious")
    sc_path = write_scenario(drop_doc(), tmp_path / "ok.toml")
    r = CliRunner().invoke(main, ["run", sc_path, "-o", str(out), "--quiet"])
    assert r.exit_code == 2 and "exists" in r.output
    assert out.read_bytes() == b"precious"


def test_check_prints_the_plan(tmp_path):
    r = CliRunner().invoke(main, ["check", str(REPO / "scenarios" / "brick_drop.toml")])
    assert r.exit_code == 0, r.output
    for fragment in ("mass 0.0062", "critical time step", "brick / forex", "time step used"):
        assert fragment in r.output


def test_info_reads_a_finished_run(tmp_path):
    sc_path = write_scenario(drop_doc(), tmp_path / "ok.toml")
    out = tmp_path / "ok.h5"
    r = CliRunner().invoke(main, ["run", sc_path, "-o", str(out), "--quiet"])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(main, ["info", str(out), "--rebound"])
    assert r.exit_code == 0, r.output
    assert "complete" in r.output and "(v_out / v_in)^2" in r.output
    assert "wall time:" in r.output and "all sessions" in r.output


def test_unstable_dt_is_stopped_by_the_guard_and_the_checkpoint_survives(tmp_path):
    """Forced past the stability limit, the run must stop with a message, not explode silently."""
    doc = drop_doc(duration=0.3)
    doc["bodies"][0]["position"] = [0.0, 0.0049, 0.0]          # resting contact from the start
    doc["bodies"][0]["orientation_deg"] = [90.0, 0.0, 0.0]
    doc["bodies"][0]["velocity"] = [0.0, 0.0, 0.0]
    doc["bodies"][0]["angular_velocity"] = [0.0, 0.0, 0.0]
    doc["interactions"][0]["en2"] = 1.0                        # no hysteresis to hide the growth
    doc["simulation"]["dt"] = 4.0e-4                           # ~8x the critical step
    out = tmp_path / "unstable.h5"
    sc_path = write_scenario(doc, tmp_path / "unstable.toml")
    r = CliRunner().invoke(main, ["run", sc_path, "-o", str(out), "--quiet", "--allow-unstable-dt"])
    assert r.exit_code == 3, r.output
    assert "unstable" in r.output or "non-finite" in r.output
    assert "checkpoint" in r.output
    with read_run(out) as run:
        assert run.status == "failed"
        assert run.has_checkpoint
        assert "failure" in run.attrs
        ck = run.load_checkpoint()
    assert np.all(np.isfinite(ck["pos"])) and np.all(np.isfinite(ck["vel"]))
