"""Stages of a run: what each stage changes, when it ends, and saved packings.

A scenario runs as a sequence of stages (``[[stages]]``; without them, one
stage of ``simulation.duration``).  At a stage's start the contact law of the
stage (base values with the stage's overrides), its gravity and its support
removals take effect; a stage ends after its ``duration``, or, for
``until = "rest"``, at the first snapshot at which the kinetic energy of the
free bodies has stayed below ``rest_kinetic_energy`` for ``rest_time``, or at
its ``max_duration`` cap.

The run loop (dembox/run.py) drives a :class:`StageRunner`; its state goes into
every checkpoint (``stage_*`` entries), so that ``--resume`` continues inside
the right stage, bit for bit.

Packings: a stage with ``save_state = "file.h5"`` writes the complete engine
state at its end into that file, under a key that hashes everything that
determines that state (see :func:`packing_key`).  A later run of a scenario
whose key matches loads it and starts with the next stage.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path

from . import PHYSICS_VERSION

import numpy as np
import tomli_w

from .model import build_law

REASONS = ("duration", "rest", "max_duration")
REASON_CODE = {r: k for k, r in enumerate(REASONS)}
PACKING_FORMAT = "dembox-packing"
PACKING_VERSION = 1

#: checkpoint entries of the stage runner, with their units
CHECKPOINT_UNITS = {"stage_index": "1", "stage_start_step": "1", "stage_rest_since": "1",
                    "stage_record_start": "1", "stage_record_end": "1", "stage_record_reason": "1",
                    "stage_log": "1"}


class StageError(Exception):
    """A stage plan that cannot run (exit status 2)."""


@dataclass
class StagePlan:
    spec: object              # StageSpec
    law: object               # model.Law of the stage
    gravity: np.ndarray       # m/s2
    steps: int                # duration stage: its steps; until-rest stage: the cap
    rest: bool                # until = "rest"
    rest_ke: float            # J
    rest_time: float          # s

    @property
    def name(self) -> str:
        return self.spec.name


def _steps(seconds: float, dt: float) -> int:
    return max(1, int(math.ceil(seconds / dt - 1e-9)))


def plan_stages(scenario, model) -> list[StagePlan]:
    """The stages of the run, with laws and step counts at the model's time step.

    Reads model.time_step, which build_model decided from every stage's contact law
    (dembox.model.decide_time_step); changes nothing."""
    mat_index = {m: k for k, m in enumerate(model.material_names)}
    dt = model.time_step.dt
    out = []
    for st in scenario.run_stages():
        law = build_law(st.interactions, mat_index, scenario.simulation.handover) if scenario.stages else model.law
        rest = st.until == "rest"
        steps = _steps(st.duration if not rest else st.max_duration, dt)
        out.append(StagePlan(spec=st, law=law, gravity=np.asarray(st.gravity, float), steps=steps,
                             rest=rest, rest_ke=float(st.rest_kinetic_energy or 0.0),
                             rest_time=float(st.rest_time)))
    return out


def kinetic_energy(sim) -> float:
    """Kinetic energy of the free bodies, those that left the domain excepted (they fall
    for ever: Simulation.mark_left_domain)."""
    return sim.kinetic_energy_in_domain()


class StageRunner:
    """Which stage the run is in, when it ends, and what changes at each start."""

    def __init__(self, scenario, model, sim, plan: list[StagePlan], snapshot_steps: int,
                 stream=None):
        self.scenario = scenario
        self.model = model
        self.sim = sim
        self.plan = plan
        self.snapshot_steps = snapshot_steps
        self.stream = stream
        self.index = 0
        self.start_step = 0
        self.rest_since = -1
        self.last_kinetic: float | None = None   # J, at the current stage's last rest check
        self.records: list[dict] = []      # one per finished stage (the stage log)
        self.warnings: list[str] = []
        self.progress_shown = False        # set by the run loop while a progress line is on screen

    # ------------------------------------------------------------------ state
    @property
    def finished(self) -> bool:
        return self.index >= len(self.plan)

    @property
    def current(self) -> StagePlan:
        return self.plan[self.index]

    @property
    def staged(self) -> bool:
        return bool(self.scenario.stages)

    def boundary_step(self) -> int:
        """The step at which the current stage ends at the latest."""
        return self.start_step + self.current.steps

    def planned_total(self) -> int:
        """Steps of the whole run: finished stages as run, the others at their longest."""
        return self.start_step + sum(p.steps for p in self.plan[self.index:]) if not self.finished \
            else self.records[-1]["end_step"] if self.records else 0

    def checkpoint_entries(self) -> dict:
        return {
            "stage_index": int(self.index),
            "stage_start_step": int(self.start_step),
            "stage_rest_since": int(self.rest_since),
            "stage_record_start": np.array([r["start_step"] for r in self.records], np.int64),
            "stage_record_end": np.array([r["end_step"] for r in self.records], np.int64),
            "stage_record_reason": np.array([REASON_CODE[r["reason"]] for r in self.records], np.int64),
            "stage_log": json.dumps({"records": self.records, "warnings": self.warnings}),
        }

    def restore(self, ckpt: dict, begun: bool = True) -> None:
        """Stage state from a checkpoint; the current stage's law and gravity take effect.

        begun=False (a packing): the current stage's start actions are still to come."""
        self.index = int(ckpt["stage_index"])
        self.start_step = int(ckpt["stage_start_step"])
        self.rest_since = int(ckpt["stage_rest_since"])
        log = json.loads(str(ckpt["stage_log"]))
        self.records = list(log["records"])
        self.warnings = list(log.get("warnings", []))
        if begun and not self.finished:
            self._apply_law_and_gravity(self.current)

    # ------------------------------------------------------------------ transitions
    def _apply_law_and_gravity(self, p: StagePlan) -> None:
        self.sim.set_law(p.law)
        self.model.gravity[...] = p.gravity

    def begin_first(self) -> None:
        """Stage 0 before the engine is initialised: its law and gravity; then initialise
        and take out its supports."""
        p = self.plan[0]
        self._apply_law_and_gravity(p)
        self.sim.initialise()
        if p.spec.remove:
            self.sim.remove_supports(list(p.spec.remove))
            self.sim.initial_energy = self.sim.energies()
        self.index, self.start_step, self.rest_since = 0, self.sim.step, -1

    def changes_energy_reference(self, k: int) -> bool:
        """Whether stage k (k >= 1) changes gravity or the contact law: its start then
        re-evaluates the energy terms, which become the reference of the budget."""
        p = self.plan[k]
        prev = self.plan[k - 1]
        return (not np.array_equal(p.gravity, prev.gravity)
                or any(not np.array_equal(getattr(p.law, f), getattr(prev.law, f)) for f in p.law._fields))

    def reference_start(self, current_begun: bool = True) -> tuple[int, int]:
        """(step, stage index) at which the energy reference now in force was taken: the start
        of the latest begun stage that changed gravity or the contact law, or step 0.

        current_begun=False: the current stage's start actions are still to come (a packing
        just loaded)."""
        last = min(self.index, len(self.plan) - 1)
        for k in range(last, 0, -1):
            started = k < self.index or (k == self.index and current_begun and not self.finished)
            if started and self.changes_energy_reference(k):
                start = self.start_step if k == self.index else next(
                    r["start_step"] for r in self.records if r["index"] == k)
                return int(start), k
        return 0, 0

    def begin(self, k: int) -> bool:
        """Start stage k (k >= 1) at the current step: law, gravity, removals.

        Returns True when the stage changed gravity or the contact law (the energy
        reference is then taken again, here)."""
        p = self.plan[k]
        changed = self.changes_energy_reference(k)
        self._apply_law_and_gravity(p)
        if p.spec.remove or changed:
            # rebuild the lists and re-evaluate forces and accelerations with the new scene
            self.sim.remove_supports(list(p.spec.remove))
        if changed:
            # the energy guard measures growth from here (potential and elastic energy changed)
            self.sim.initial_energy = self.sim.energies()
        self.index, self.start_step, self.rest_since = k, self.sim.step, -1
        self.last_kinetic = None
        return changed

    def check_end(self) -> str | None:
        """Why the current stage ends at this step, or None (call after every advance)."""
        p = self.current
        step = self.sim.step
        done = step - self.start_step
        if not p.rest:
            return "duration" if done >= p.steps else None
        at_snapshot = step % self.snapshot_steps == 0
        if at_snapshot or done >= p.steps:
            ke = kinetic_energy(self.sim)
            self.last_kinetic = ke
            if ke < p.rest_ke:
                if self.rest_since < 0:
                    self.rest_since = step
                if (step - self.rest_since) * self.sim.dt >= p.rest_time - 1e-12:
                    return "rest"
            else:
                self.rest_since = -1
        if done >= p.steps:
            return "max_duration"
        return None

    def rest_progress(self) -> tuple[float, float] | None:
        """(kinetic energy at the stage's last snapshot, its rest threshold), both J, while
        an until-rest stage runs and has been checked; None otherwise."""
        if self.finished:
            return None
        p = self.current
        if not p.rest or self.last_kinetic is None:
            return None
        return self.last_kinetic, p.rest_ke

    def end(self, reason: str, measures: dict | None = None) -> dict:
        """Close the current stage (the next one is started with begin())."""
        p = self.current
        sim = self.sim
        ke = kinetic_energy(sim)
        rec = {"index": self.index, "name": p.name, "start_step": self.start_step, "end_step": sim.step,
               "start_time": self.start_step * sim.dt, "end_time": sim.time, "reason": reason,
               "kinetic_energy": ke}
        if measures:
            rec["fills"] = measures
        self.records.append(rec)
        if reason == "max_duration":
            msg = (f"stage '{p.name}' reached max_duration = {p.spec.max_duration:g} s without coming "
                   f"to rest (kinetic energy {ke:.4g} J, rest below {p.rest_ke:.4g} J)")
            self.warnings.append(msg)
            self.notice(f"warning: {msg}")
        return rec

    def notice(self, message: str) -> None:
        stream = self.stream or sys.stderr
        # on a line of its own even while the progress line (no newline) is shown
        stream.write(("\n" if self.progress_shown else "") + message + "\n")
        stream.flush()

    # ------------------------------------------------------------------ run-file records
    def stage_row(self, rec: dict) -> dict:
        return {"index": rec["index"], "start_step": rec["start_step"], "end_step": rec["end_step"],
                "start_time": rec["start_time"], "end_time": rec["end_time"],
                "reason": REASON_CODE[rec["reason"]], "kinetic_energy": rec["kinetic_energy"]}

    def attrs(self) -> dict:
        out = {"stages": json.dumps(self.records),
               "current_stage": self.current.name if not self.finished else "",
               "stage_warnings": "\n".join(self.warnings),
               "total_steps": int(self.planned_total())}
        return out


def stage_series_specs():
    from .store import SeriesSpec
    return {
        "index": SeriesSpec((), "i8", "1", "stage index in [[stages]] (one row per finished stage)"),
        "start_step": SeriesSpec((), "i8", "1", "first step of the stage"),
        "end_step": SeriesSpec((), "i8", "1", "step at which the stage ended"),
        "start_time": SeriesSpec((), "f8", "s", "simulated time at the stage's start"),
        "end_time": SeriesSpec((), "f8", "s", "simulated time at the stage's end"),
        "reason": SeriesSpec((), "i8", "1", "why the stage ended: 0 duration, 1 rest, 2 max_duration"),
        "kinetic_energy": SeriesSpec((), "f8", "J", "kinetic energy of the free bodies at the stage's end"),
    }


# --------------------------------------------------------------------------- packings
def _sorted_recursively(v):
    if isinstance(v, dict):
        return {k: _sorted_recursively(v[k]) for k in sorted(v)}
    if isinstance(v, list):
        return [_sorted_recursively(x) for x in v]
    return v


def packing_key(scenario, model, k: int) -> str:
    """SHA-256 of everything that determines the state at the end of stage k.

    The scenario document (as parsed) without what cannot change that state: the
    title, the output file and checkpoint interval, the [analysis] table, the stages
    after k and the save_state file names; plus the time step and Verlet skin actually used
    and the engine's PHYSICS_VERSION (a packing settled by another model is not reused).  Fills
    are part of the document (their spec and seed), and so are the shapes,
    materials, base and stage interactions, supports, gravity and snapshot interval
    (rest is checked at snapshots)."""
    doc = tomllib.loads(scenario.text)
    doc.pop("title", None)
    doc.pop("analysis", None)          # post-processing only
    out = doc.get("output", {})
    doc["output"] = {"snapshot_every": out.get("snapshot_every")}
    doc.get("simulation", {}).pop("allow_unstable_dt", None)
    stages = [dict(st) for st in doc.get("stages", [])[: k + 1]]
    for st in stages:
        st.pop("save_state", None)
    doc["stages"] = stages
    payload = {"packing_format": PACKING_VERSION, "physics": PHYSICS_VERSION, "scenario": doc,
               "dt": repr(float(model.time_step.dt)), "skin": repr(float(model.skin))}
    return hashlib.sha256(tomli_w.dumps(_sorted_recursively(payload)).encode("utf-8")).hexdigest()


def save_packing(path: Path, key: str, checkpoint: dict, meta: dict) -> None:
    """Add (or replace) the packing `key` in `path`, atomically (copy, write, rename).

    Several runs may save packings into one file at the same time (a sweep): an
    exclusive lock on `path.lock` serialises the copy-write-rename, and each
    writer's temporary file has its own name, so no packing is lost."""
    import fcntl
    import tempfile

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(path.name + ".lock"), "a") as lock:
        fcntl.flock(lock.fileno(), fcntl.LOCK_EX)
        fd, name = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
        os.close(fd)
        _write_packing(path, Path(name), key, checkpoint, meta)


def _write_packing(path: Path, tmp: Path, key: str, checkpoint: dict, meta: dict) -> None:
    import h5py

    if path.exists():
        shutil.copyfile(path, tmp)
    else:
        tmp.unlink()
    try:
        with h5py.File(tmp, "a") as f:
            f.attrs["format"] = PACKING_FORMAT
            f.attrs["format_version"] = PACKING_VERSION
            if key in f:
                del f[key]
            g = f.create_group(key)
            for name, value in meta.items():
                g.attrs[name] = value
            for name, value in checkpoint.items():
                if isinstance(value, str):
                    ds = g.create_dataset(name, data=value, dtype=h5py.string_dtype("utf-8"))
                    ds.attrs["pytype"] = "str"
                elif isinstance(value, (bool, np.bool_)):
                    ds = g.create_dataset(name, data=bool(value))
                    ds.attrs["pytype"] = "bool"
                elif isinstance(value, (int, np.integer)) and not isinstance(value, np.ndarray):
                    ds = g.create_dataset(name, data=np.int64(value))
                    ds.attrs["pytype"] = "int"
                elif isinstance(value, (float, np.floating)) and not isinstance(value, np.ndarray):
                    ds = g.create_dataset(name, data=np.float64(value))
                    ds.attrs["pytype"] = "float"
                else:
                    ds = g.create_dataset(name, data=np.asarray(value))
                    ds.attrs["pytype"] = "ndarray"
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def load_packing(path: Path, key: str) -> tuple[dict, dict] | None:
    """(checkpoint, meta) of packing `key` in `path`, or None when the file lacks it.

    Raises OSError / ValueError for a file that is not a packing file."""
    import h5py

    with h5py.File(path, "r") as f:
        if f.attrs.get("format") != PACKING_FORMAT:
            raise ValueError(f"{path} is not a dembox packing file")
        if key not in f:
            return None
        g = f[key]
        meta = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in g.attrs.items()}
        out = {}
        for name, ds in g.items():
            kind = ds.attrs.get("pytype", "ndarray")
            if kind == "str":
                v = ds[()]
                out[name] = v.decode("utf-8") if isinstance(v, bytes) else str(v)
            elif kind == "int":
                out[name] = int(ds[()])
            elif kind == "float":
                out[name] = float(ds[()])
            elif kind == "bool":
                out[name] = bool(ds[()])
            else:
                out[name] = np.array(ds[()])
        return out, meta


def packing_keys(path: Path) -> list[str]:
    import h5py

    with h5py.File(path, "r") as f:
        return sorted(f.keys())


def stage_report(scenario) -> list[str]:
    """Lines describing the stages (for `dembox check`)."""
    if not scenario.stages:
        return [f"stages: one, {scenario.simulation.duration:g} s (no [[stages]])"]
    lines = [f"stages: {len(scenario.stages)}, at most {scenario.simulation.duration:g} s in all"]
    for st in scenario.stages:
        if st.until == "rest":
            how = (f"until rest (kinetic energy < {st.rest_kinetic_energy:.3g} J for {st.rest_time:g} s), "
                   f"at most {st.max_duration:g} s")
        else:
            how = f"{st.duration:g} s"
        extra = []
        if tuple(st.gravity) != tuple(scenario.simulation.gravity):
            extra.append("gravity [" + ", ".join(f"{g:g}" for g in st.gravity) + "] m/s2")
        for pair in st.overridden:
            it = next(i for i in st.interactions if tuple(sorted(i.pair)) == pair)
            extra.append(f"{pair[0]} / {pair[1]}: kn = {it.kn:g}, en2 = {it.en2:g}, kt/kn = {it.kt_kn:g}, "
                         f"mu = {it.mu:g}")
        if st.remove:
            extra.append("removes " + ", ".join(st.remove))
        if st.save_state:
            extra.append(f"saves its end state to {st.save_state}")
        lines.append(f"  [{st.index}] {st.name}: {how}" + "".join(f"; {e}" for e in extra))
    return lines
