"""Tests of dembox.store: the HDF5 run file (round trips, refusals, atomic commits, kill -9)."""

from __future__ import annotations

import hashlib
import os
import pathlib
import random
import signal
import subprocess
import sys
import textwrap
import time

import h5py
import numpy as np
import pytest

from dembox import store as store_mod
from dembox.store import RunStore, SeriesSpec, StoreError, read_run

REPO = pathlib.Path(__file__).resolve().parents[1]
HASH = "0" * 63 + "1"
N = 4


def _series(n=N):
    return {
        "snapshots": {
            "time": SeriesSpec((), "f8", "s", "simulated time"),
            "position": SeriesSpec((n, 3), "f8", "m", "centre of mass position"),
            "orientation": SeriesSpec((n, 4), "f8", "1", "orientation quaternion [w,x,y,z]"),
        },
        "energy": {
            "time": SeriesSpec((), "f8", "s", "simulated time"),
            "kinetic": SeriesSpec((), "f8", "J", "kinetic energy"),
        },
        "contacts": {
            "time": SeriesSpec((), "f8", "s", "simulated time"),
            "count": SeriesSpec((), "i8", "1", "number of contacts"),
        },
    }


def _model(n=N):
    return {
        "bodies": {
            "mass": np.linspace(1.0, 2.0, n),
            "inertia": np.arange(3 * n, dtype="f8").reshape(n, 3),
            "shape_index": np.arange(n, dtype=np.int64),
            "count": n,
            "density": 2650.0,
            "material": "granite ü",
        },
        "shapes/brick": {"vertices": np.ones((8, 3)), "radius": 0.01},
    }


def _model_units():
    return {
        "bodies/mass": "kg",
        "bodies/inertia": "kg m2",
        "bodies/shape_index": "1",
        "bodies/count": "1",
        "bodies/density": "kg m-3",
        "bodies/material": "1",
        "shapes/brick/vertices": "m",
        "shapes/brick/radius": "m",
    }


SCENARIO = 'format = 1\ntitle = "brick drop ⛰"\n[simulation]\ndt = 1e-5\n'


def _create(path, **kw):
    args = dict(
        scenario_text=SCENARIO,
        scenario_hash=HASH,
        title="brick drop",
        model=_model(),
        model_units=_model_units(),
        series=_series(),
        attrs={"seed": 7, "note": "test run", "gravity": [0.0, 0.0, -9.81]},
    )
    args.update(kw)
    return RunStore.create(path, **args)


def _rows(k, start=0):
    t = np.arange(start, start + k, dtype="f8") * 0.5
    return {
        "snapshots": {
            "time": t,
            "position": np.random.default_rng(start).random((k, N, 3)),
            "orientation": np.tile([1.0, 0, 0, 0], (k, N, 1)),
        },
        "energy": {"time": t, "kinetic": t * 2},
        "contacts": {"time": t, "count": np.arange(start, start + k)},
    }


CP_UNITS = {"step": "1", "time": "s", "position": "m", "velocity": "m s-1"}


def _checkpoint(step):
    return {
        "step": step,
        "time": step * 0.5,
        "position": np.full((N, 3), float(step)),
        "velocity": np.zeros((N, 3)),
    }


def _digest(p):
    return hashlib.sha256(pathlib.Path(p).read_bytes()).hexdigest()


# --------------------------------------------------------------- round trips


def test_create_layout_and_read_run(tmp_path):
    p = tmp_path / "run.h5"
    st = _create(p)
    assert st.path == p and p.exists() and not (tmp_path / "run.h5.tmp").exists()
    assert st.rows == {"snapshots": 0, "energy": 0, "contacts": 0}
    with read_run(p) as r:
        assert r.title == "brick drop"
        assert r.scenario_text == SCENARIO
        assert r.scenario_hash == HASH
        assert r.status == "running"
        assert r.format_version == 1
        assert r.attrs["format"] == "dembox-run"
        assert r.attrs["seed"] == 7 and r.attrs["note"] == "test run"
        np.testing.assert_array_equal(r.attrs["gravity"], [0.0, 0.0, -9.81])
        assert r.created.endswith("Z") and "T" in r.created
        assert r.dembox_version
        assert not r.has_checkpoint and r.checkpoint_attrs == {}
        assert sorted(r.series_groups) == ["contacts", "energy", "snapshots"]
        assert r.units("snapshots") == {"time": "s", "position": "m", "orientation": "1"}
        assert r.long_names("energy")["kinetic"] == "kinetic energy"
        snaps = r.series("snapshots")
        assert snaps["position"].shape == (0, N, 3) and snaps["position"].dtype == np.float64
        assert r.series("contacts")["count"].dtype == np.int64
        # model round trip: same structure, types and values
        m = r.model
        assert set(m) == {"bodies", "shapes/brick"}
        want = _model()
        for g in want:
            assert set(m[g]) == set(want[g])
            for k, v in want[g].items():
                got = m[g][k]
                assert type(got) is type(v), (g, k)
                if isinstance(v, np.ndarray):
                    assert got.dtype == v.dtype and got.tobytes() == v.tobytes()
                else:
                    assert got == v
        assert r.model_units == _model_units()
    # every dataset carries non-empty units; chunked resizable series
    with h5py.File(p, "r") as f:
        def check(name, obj):
            if isinstance(obj, h5py.Dataset):
                assert obj.attrs.get("units"), name
        f.visititems(check)
        ds = f["snapshots/position"]
        assert ds.maxshape == (None, N, 3) and ds.chunks is not None
        for key in ("format", "format_version", "title", "scenario_hash", "status", "created", "updated",
                    "dembox_version"):
            assert key in f.attrs


def test_commit_series_and_checkpoint(tmp_path):
    p = tmp_path / "run.h5"
    st = _create(p)
    st.commit(_rows(3), _checkpoint(3), CP_UNITS)
    st.commit(_rows(0, 3), _checkpoint(3), CP_UNITS)  # zero rows is fine
    # ints are accepted into float series (same_kind cast)
    r2 = _rows(2, 3)
    r2["energy"]["time"] = np.array([1, 2])
    st.commit(r2, _checkpoint(5), CP_UNITS, attrs={"note": "updated"})
    assert st.rows == {"snapshots": 5, "energy": 5, "contacts": 5}
    with read_run(p) as r:
        s = r.series("snapshots")
        assert s["time"].tolist() == [0.0, 0.5, 1.0, 1.5, 2.0]
        np.testing.assert_array_equal(s["position"][3:], _rows(2, 3)["snapshots"]["position"])
        assert r.series("energy")["time"].tolist() == [0.0, 0.5, 1.0, 1.0, 2.0]
        assert r.series("contacts", names=["count"], rows=slice(1, 3))["count"].tolist() == [1, 2]
        assert r.rows("contacts") == 5
        assert r.attrs["note"] == "updated" and r.attrs["commits"] == 3
        ca = r.checkpoint_attrs
        assert ca["step"] == 5 and ca["time"] == 2.5
        assert ca["rows_snapshots"] == ca["rows_energy"] == ca["rows_contacts"] == 5
        assert r.checkpoint_units == CP_UNITS
        assert r.load_checkpoint()["position"][0, 0] == 5.0


def test_checkpoint_bit_exact_round_trip(tmp_path):
    p = tmp_path / "run.h5"
    st = _create(p)
    weird = np.array([np.nan, -0.0, np.inf, -np.inf, 5e-324, 1.0000000000000002, np.pi])
    weird_bits = weird.view(np.uint64).copy()
    weird_bits[0] = 0x7FF8_0000_DEAD_BEEF  # NaN with a payload
    cp = {
        "step": 123456789012,
        "time": 0.1 + 0.2,
        "dt": 1e-7,
        "flag": True,
        "label": "état",
        "weird": weird_bits.view(np.float64),
        "ints": np.array([np.iinfo(np.int64).min, -1, 0, np.iinfo(np.int64).max], dtype=np.int64),
        "u8": np.arange(7, dtype=np.uint8),
        "f32": np.array([1.1, 2.2], dtype=np.float32),
        "c": np.array([1 + 2j]),
        "mask": np.array([True, False, True]),
        "empty": np.zeros((0, 3)),
        "empty_i": np.zeros(0, dtype=np.int64),
        "zero_d": np.array(2.5),
        "np_scalar": np.float32(0.25),
        "np_int": np.int32(-3),
        "rng": np.array([2**63 + 5, 17], dtype=np.uint64),
        "matrix": np.asfortranarray(np.arange(12.0).reshape(3, 4)),
    }
    units = {k: "1" for k in cp}
    st.commit(None, cp, units)
    for got in (st.load_checkpoint(), RunStore.open_resume(p, scenario_hash=HASH).load_checkpoint(),
                read_run(p).load_checkpoint()):
        assert set(got) == set(cp)
        for k, v in cp.items():
            g = got[k]
            assert type(g) is type(v), (k, type(g), type(v))
            if isinstance(v, (np.ndarray, np.generic)):
                assert g.dtype == v.dtype and np.shape(g) == np.shape(v), k
                assert np.ascontiguousarray(g).tobytes() == np.ascontiguousarray(v).tobytes(), k
            else:
                assert g == v, k
    assert read_run(p).checkpoint_attrs["step"] == 123456789012


# -------------------------------------------------------------- refusals


def test_refuse_existing_path(tmp_path):
    p = tmp_path / "run.h5"
    p.write_bytes(b"precious data")
    with pytest.raises(StoreError, match="exists"):
        _create(p)
    assert p.read_bytes() == b"precious data"
    assert sorted(os.listdir(tmp_path)) == ["run.h5"]
    st = _create(p, overwrite=True)
    assert read_run(p).status == "running" and st.rows["energy"] == 0
    with pytest.raises(StoreError, match="exists"):
        _create(p)
    assert sorted(os.listdir(tmp_path)) == ["run.h5"]


@pytest.mark.parametrize(
    "change",
    [
        dict(model={"bodies": {"x": object()}}, model_units={"bodies/x": "1"}),
        dict(model={"bodies": {"x": np.array(["a", "b"])}}, model_units={"bodies/x": "1"}),
        dict(model={"bodies": {"x": 1.0}}, model_units={}),
        dict(model={"bodies": {"x": 1.0}}, model_units={"bodies/x": ""}),
        dict(model={"bodies": {"x": 1.0}}, model_units={"bodies/x": "1", "bodies/y": "m"}),
        dict(model={"bodies": {"x": 2**70}}, model_units={"bodies/x": "1"}),
        dict(model={"bad/": {"x": 1.0}}, model_units={"bad//x": "1"}),
        dict(series={"energy": {"e": SeriesSpec((), "f8", "", "energy")}}),
        dict(series={"energy": {"e": SeriesSpec((), "U8", "1", "energy")}}),
        dict(series={"energy": {"e": SeriesSpec((0, 3), "f8", "m", "x")}}),
        dict(series={"checkpoint": {"e": SeriesSpec((), "f8", "J", "x")}}),
        dict(series={"energy": {}}),
        dict(attrs={"status": "complete"}),
        dict(attrs={"x": None}),
        dict(scenario_text=None),
        dict(scenario_hash=""),
    ],
)
def test_bad_input_creates_nothing(tmp_path, change):
    p = tmp_path / "run.h5"
    with pytest.raises(StoreError):
        _create(p, **change)
    assert os.listdir(tmp_path) == []
    # and an existing file is not damaged either
    _create(p)
    before = _digest(p)
    with pytest.raises(StoreError):
        _create(p, overwrite=True, **change)
    assert _digest(p) == before and os.listdir(tmp_path) == ["run.h5"]


def test_missing_directory(tmp_path):
    with pytest.raises(StoreError, match="does not exist"):
        _create(tmp_path / "nope" / "run.h5")
    assert os.listdir(tmp_path) == []


def test_bad_commits_leave_file_untouched(tmp_path):
    p = tmp_path / "run.h5"
    st = _create(p)
    st.commit(_rows(2), _checkpoint(2), CP_UNITS)
    before = _digest(p)
    bad = []
    r = _rows(2, 2)
    r["energy"]["kinetic"] = r["energy"]["kinetic"][:1]
    bad.append((r, _checkpoint(4), CP_UNITS))  # unequal rows in a group
    r = _rows(2, 2)
    del r["snapshots"]["orientation"]
    bad.append((r, _checkpoint(4), CP_UNITS))  # missing dataset
    r = _rows(2, 2)
    r["snapshots"]["position"] = r["snapshots"]["position"][:, :2]
    bad.append((r, _checkpoint(4), CP_UNITS))  # wrong row shape
    r = _rows(1, 2)
    r["snapshots"]["time"] = 1.0
    bad.append((r, _checkpoint(3), CP_UNITS))  # no leading row axis
    r = _rows(2, 2)
    r["contacts"]["count"] = np.array([1.5, 2.5])
    bad.append((r, _checkpoint(4), CP_UNITS))  # float into int series
    bad.append(({"nosuch": {}}, _checkpoint(4), CP_UNITS))
    bad.append((_rows(2, 2), _checkpoint(4), {**CP_UNITS, "velocity": ""}))
    bad.append((_rows(2, 2), _checkpoint(4), {k: v for k, v in CP_UNITS.items() if k != "time"}))
    bad.append((_rows(2, 2), {**_checkpoint(4), "obj": object()}, {**CP_UNITS, "obj": "1"}))
    bad.append((_rows(2, 2), {**_checkpoint(4), "a/b": 1.0}, {**CP_UNITS, "a/b": "1"}))
    for rows, cp, units in bad:
        with pytest.raises(StoreError):
            st.commit(rows, cp, units)
    with pytest.raises(StoreError):
        st.commit(_rows(1, 2), _checkpoint(3), CP_UNITS, status="bogus")
    with pytest.raises(StoreError):
        st.commit(_rows(1, 2), _checkpoint(3), CP_UNITS, attrs={"format": "x"})
    assert _digest(p) == before
    assert sorted(os.listdir(tmp_path)) == ["run.h5"]
    assert st.rows["snapshots"] == 2


@pytest.mark.parametrize("where", ["_fsync_file", "replace"])
@pytest.mark.parametrize("exc", [OSError("disk full"), KeyboardInterrupt()])
def test_failure_inside_commit_keeps_previous_state(tmp_path, monkeypatch, where, exc):
    p = tmp_path / "run.h5"
    st = _create(p)
    st.commit(_rows(2), _checkpoint(2), CP_UNITS)
    before = _digest(p)

    def boom(*a, **k):
        raise exc

    if where == "replace":
        monkeypatch.setattr(store_mod.os, "replace", boom)
    else:
        monkeypatch.setattr(store_mod, where, boom)
    with pytest.raises((StoreError, KeyboardInterrupt)):
        st.commit(_rows(2, 2), _checkpoint(4), CP_UNITS)
    monkeypatch.undo()
    assert _digest(p) == before
    assert sorted(os.listdir(tmp_path)) == ["run.h5"]
    assert st.rows["snapshots"] == 2
    st.commit(_rows(2, 2), _checkpoint(4), CP_UNITS)  # and the store still works
    assert read_run(p).checkpoint_attrs["rows_snapshots"] == 4


def test_open_resume_refusals(tmp_path):
    with pytest.raises(StoreError, match="no such file"):
        RunStore.open_resume(tmp_path / "missing.h5", scenario_hash=HASH)
    txt = tmp_path / "notes.h5"
    txt.write_text("not hdf5")
    with pytest.raises(StoreError, match="not a dembox run file"):
        RunStore.open_resume(txt, scenario_hash=HASH)
    with pytest.raises(StoreError, match="not a dembox run file"):
        read_run(txt)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["x"] = 1
    with pytest.raises(StoreError, match="not a dembox run file"):
        RunStore.open_resume(other, scenario_hash=HASH)
    p = tmp_path / "run.h5"
    st = _create(p)
    with pytest.raises(StoreError, match="no checkpoint"):
        RunStore.open_resume(p, scenario_hash=HASH)
    st.commit(_rows(1), _checkpoint(1), CP_UNITS)
    with pytest.raises(StoreError, match="the scenario changed since the run started"):
        RunStore.open_resume(p, scenario_hash="f" * 64)
    re = RunStore.open_resume(p, scenario_hash=HASH)
    assert re.rows == {"snapshots": 1, "energy": 1, "contacts": 1}
    assert re.series_specs["snapshots"]["position"] == SeriesSpec((N, 3), "<f8", "m", "centre of mass position")
    assert re.title == "brick drop" and re.status == "running"


def test_file_replaced_by_another_run(tmp_path):
    p = tmp_path / "run.h5"
    a = _create(p)
    _create(p, overwrite=True)
    before = _digest(p)
    with pytest.raises(StoreError, match="replaced by another run"):
        a.commit(_rows(1), _checkpoint(1), CP_UNITS)
    assert _digest(p) == before and sorted(os.listdir(tmp_path)) == ["run.h5"]


# ------------------------------------------------------ resume machinery


def test_truncate_to_checkpoint(tmp_path):
    p = tmp_path / "run.h5"
    st = _create(p)
    st.commit(_rows(3), _checkpoint(3), CP_UNITS)
    st.commit(_rows(2, 3), None)  # rows only: checkpoint stays at 3 rows
    assert st.rows["snapshots"] == 5 and read_run(p).checkpoint_attrs["rows_snapshots"] == 3
    re = RunStore.open_resume(p, scenario_hash=HASH)
    assert re.rows["snapshots"] == 5
    re.truncate_to_checkpoint()
    assert re.rows == {"snapshots": 3, "energy": 3, "contacts": 3}
    with read_run(p) as r:
        s = r.series("snapshots")
        assert s["time"].tolist() == [0.0, 0.5, 1.0]
        np.testing.assert_array_equal(s["position"], _rows(3)["snapshots"]["position"])
        assert r.series("contacts")["count"].tolist() == [0, 1, 2]
    before = _digest(p)
    re.truncate_to_checkpoint()  # nothing to drop: file untouched
    assert _digest(p) == before
    # the resumed run goes on appending after the checkpoint rows
    re.commit(_rows(2, 3), _checkpoint(5), CP_UNITS)
    assert read_run(p).series("energy")["time"].tolist() == [0.0, 0.5, 1.0, 1.5, 2.0]
    assert re.load_checkpoint()["step"] == 5


def test_stray_tmp_cleanup(tmp_path):
    p = tmp_path / "run.h5"
    st = _create(p)
    st.commit(_rows(1), _checkpoint(1), CP_UNITS)
    tmp = tmp_path / "run.h5.tmp"
    tmp.write_bytes(b"half a commit")
    with read_run(p) as r:  # readers never touch the .tmp (a writer may own it)
        assert r.rows("energy") == 1
    assert tmp.exists()
    RunStore.open_resume(p, scenario_hash=HASH)
    assert not tmp.exists()
    # a stray .tmp of a killed create, with no run file, is removed by the next create
    q = tmp_path / "new.h5"
    (tmp_path / "new.h5.tmp").write_bytes(b"half a create")
    _create(q)
    assert sorted(os.listdir(tmp_path)) == ["new.h5", "run.h5"]


def test_finish_and_status(tmp_path):
    p = tmp_path / "run.h5"
    st = _create(p)
    st.commit(_rows(1), _checkpoint(1), CP_UNITS)
    with pytest.raises(StoreError):
        st.finish("done")
    st.finish("interrupted", attrs={"stopped_at_step": 1})
    with read_run(p) as r:
        assert r.status == "interrupted" and r.attrs["stopped_at_step"] == 1
    re = RunStore.open_resume(p, scenario_hash=HASH)
    assert re.status == "interrupted"
    re.commit(_rows(1, 1), _checkpoint(2), CP_UNITS)
    assert read_run(p).status == "running"
    re.finish()
    r = read_run(p)
    assert r.status == "complete" and r.updated >= r.created
    r.close()
    with pytest.raises(StoreError, match="closed"):
        r.series("energy")


def test_open_reader_keeps_consistent_view(tmp_path):
    p = tmp_path / "run.h5"
    st = _create(p)
    st.commit(_rows(2), _checkpoint(2), CP_UNITS)
    with read_run(p) as old:
        st.commit(_rows(3, 2), _checkpoint(5), CP_UNITS)
        assert old.rows("snapshots") == 2 and old.checkpoint_attrs["step"] == 2
        assert old.load_checkpoint()["step"] == 2
        with read_run(p) as new:
            assert new.rows("snapshots") == 5 and new.checkpoint_attrs["step"] == 5


def test_file_size_stays_bounded(tmp_path):
    """Replacing /checkpoint must reuse the space of the previous one."""
    p = tmp_path / "run.h5"
    st = _create(p)
    big = {"x": np.zeros(50_000)}  # 400 kB checkpoint
    for i in range(20):
        st.commit(None, {**big, "step": i}, {"x": "m", "step": "1"})
    assert os.path.getsize(p) < 3 * 400_000


# ---------------------------------------------------------------- kill -9

CHILD = textwrap.dedent(
    """
    import sys, pathlib
    import numpy as np
    from dembox.store import RunStore, SeriesSpec, StoreError

    path = pathlib.Path(sys.argv[1]); HASH = sys.argv[2]; N = 1500
    SERIES = {
        "snapshots": {"time": SeriesSpec((), "f8", "s", "time"),
                      "position": SeriesSpec((N, 3), "f8", "m", "position")},
        "energy": {"time": SeriesSpec((), "f8", "s", "time"), "kinetic": SeriesSpec((), "f8", "J", "ke")},
        "contacts": {"count": SeriesSpec((), "i8", "1", "contacts")},
    }
    UNITS = {"step": "1", "time": "s", "state": "m", "ids": "1"}

    def checkpoint(step):
        return {"step": step, "time": step * 0.5,
                "state": np.arange(20_000 + 500 * step, dtype="f8") * step,
                "ids": np.arange(step, dtype=np.int64)}

    if path.exists():
        st = RunStore.open_resume(path, scenario_hash=HASH)
        st.truncate_to_checkpoint()
        step = st.load_checkpoint()["step"]
        assert st.rows["snapshots"] == step, (st.rows, step)
    else:
        st = RunStore.create(path, scenario_text="x = 1\\n", scenario_hash=HASH, title="kill test",
                             model={"bodies": {"mass": np.ones(N)}}, model_units={"bodies/mass": "kg"},
                             series=SERIES)
        step = 0
        st.commit({}, checkpoint(0), UNITS)
    print("ready", step, flush=True)
    while True:
        step += 1
        rows = {"snapshots": {"time": [step * 0.5], "position": np.full((1, N, 3), float(step))},
                "energy": {"time": np.full(3, step * 0.5), "kinetic": np.full(3, float(step))},
                "contacts": {"count": np.full(2, step)}}
        # every third step appends rows without a new checkpoint
        st.commit(rows, None if step % 3 == 0 else checkpoint(step), UNITS, status="running")
    """
)


def _check_after_kill(p):
    """Everything a killed run must still offer; returns (checkpoint step, rows in file)."""
    with read_run(p) as r:
        assert r.status == "running" and r.title == "kill test"
        if not r.has_checkpoint:
            # killed between create() and the first commit: the reader says so, and resuming refuses
            assert r.checkpoint_attrs == {}
            with pytest.raises(StoreError, match="no checkpoint"):
                r.load_checkpoint()
            with pytest.raises(StoreError, match="no checkpoint"):
                RunStore.open_resume(p, scenario_hash=HASH)
            raise StoreError(f"{p}: no checkpoint")
        ca = r.checkpoint_attrs
        step = ca["step"]
        ns = r.rows("snapshots")
        assert ca["rows_snapshots"] == step and ca["rows_energy"] == 3 * step and ca["rows_contacts"] == 2 * step
        assert ns >= step and r.rows("energy") == 3 * ns and r.rows("contacts") == 2 * ns
        s = r.series("snapshots")
        assert s["time"].tolist() == [0.5 * (i + 1) for i in range(ns)]
        if ns:
            assert (s["position"][:, 0, 0] == np.arange(1, ns + 1)).all()
            assert (s["position"][-1] == float(ns)).all()
        assert r.series("contacts")["count"].tolist() == [i + 1 for i in range(ns) for _ in range(2)]
        assert r.load_checkpoint()["step"] == step
    st = RunStore.open_resume(p, scenario_hash=HASH)
    assert not pathlib.Path(str(p) + ".tmp").exists()
    cp = st.load_checkpoint()
    assert cp["step"] == step and type(cp["step"]) is int and cp["time"] == step * 0.5
    want = np.arange(20_000 + 500 * step, dtype="f8") * step
    assert cp["state"].dtype == np.float64 and cp["state"].tobytes() == want.tobytes()
    assert cp["ids"].dtype == np.int64 and cp["ids"].tolist() == list(range(step))
    return step, ns


def test_kill_minus_9_at_random_moments(tmp_path):
    p = tmp_path / "run.h5"
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    rnd = random.Random(12345)
    steps, killed_mid_commit = [], 0
    for i in range(10):
        proc = subprocess.Popen([sys.executable, str(script), str(p), HASH], env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            if i % 4 == 0:
                # kill during start-up: inside create, or open_resume + truncate
                time.sleep(rnd.uniform(0.0, 0.6))
            else:
                line = proc.stdout.readline()
                assert line.startswith("ready"), (line, proc.stderr.read() if proc.poll() is not None else "")
                time.sleep(rnd.uniform(0.02, 0.3))
            assert proc.poll() is None, proc.stderr.read()
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(5)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            proc.stdout.close()
            proc.stderr.close()
        assert proc.returncode == -signal.SIGKILL
        if pathlib.Path(str(p) + ".tmp").exists():
            killed_mid_commit += 1
        if not p.exists():
            # only possible when the very first run was killed before create() finished
            assert not steps
            continue
        try:
            step, _ = _check_after_kill(p)
        except StoreError as e:
            # the first run killed between create() and its first checkpoint
            assert not steps and "no checkpoint" in str(e)
            p.unlink()
            continue
        assert not steps or step >= steps[-1]
        steps.append(step)
    print(f"kill test: checkpoint steps {steps}, killed mid-commit {killed_mid_commit}/10, file {os.path.getsize(p)} B")
    assert killed_mid_commit >= 1
    assert steps and steps[-1] > 0
    st = RunStore.open_resume(p, scenario_hash=HASH)
    st.truncate_to_checkpoint()
    with read_run(p) as r:
        assert r.rows("snapshots") == steps[-1]
