"""Run a scenario: model -> engine loop -> HDF5 store, with checkpoints and resume.

Scheduling is in whole steps: a snapshot every round(snapshot_every / dt)
steps, a checkpoint every whole number of snapshot intervals closest to
checkpoint_every; the time of step n is n * dt (never accumulated).
"""
from __future__ import annotations

import math
import signal
import sys
import time as _time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .engine.simulation import EngineError, Simulation
from .model import CONTACT_FIELDS, STATE_FIELDS, Model, build_model
from .stages import CHECKPOINT_UNITS as STAGE_CHECKPOINT_UNITS
from .stages import StageRunner, load_packing, packing_key, plan_stages, save_packing, stage_series_specs
from .store import RunStore, SeriesSpec, StoreError, read_run

ENERGY_TERMS = {
    "kinetic_translational": "translational kinetic energy, sum of m v^2 / 2",
    "kinetic_rotational": "rotational kinetic energy, sum of w . L / 2",
    "potential": "gravitational potential energy, -sum of m g . r (zero at the origin)",
    "elastic_normal_body_body": "recoverable normal elastic energy en2 kn h^2 / 2, body-body contacts",
    "elastic_normal_body_support": "recoverable normal elastic energy, body-support contacts",
    "elastic_tangential_body_body": "tangential elastic energy |ft|^2 / (2 kt), body-body contacts",
    "elastic_tangential_body_support": "tangential elastic energy, body-support contacts",
    "dissipated_normal_body_body": "energy dissipated by normal hysteresis since t = 0, body-body",
    "dissipated_normal_body_support": "energy dissipated by normal hysteresis since t = 0, body-support",
    "dissipated_friction_body_body": "energy dissipated by friction since t = 0, body-body",
    "dissipated_friction_body_support": "energy dissipated by friction since t = 0, body-support",
    "added_handover_body_body": "net elastic energy the contact model added at hand-overs since t = 0: "
                                "take-overs (contacts starting at an overlap already there) less "
                                "hand-backs (contacts dropped at an overlap still there), body-body",
    "added_handover_body_support": "net elastic energy the contact model added at hand-overs since t = 0, "
                                   "body-support",
    "total": "kinetic + potential + elastic + dissipated - added (constant up to integration error)",
}
CONTACT_COUNTS = {
    "body_body": "number of body-body contact points",
    "body_support": "number of body-support contact points",
    "vertex_vertex": "number of vertex-vertex contact points",
    "vertex_edge": "number of vertex-edge contact points",
    "edge_edge": "number of edge-edge contact points",
    "vertex_face": "number of vertex-face contact points",
}

STATE_UNITS = {"pos": "m", "quat": "1", "vel": "m/s", "angvel": "rad/s", "angmom": "kg m2/s",
               "acc": "m/s2", "angacc": "rad/s2", "force": "N", "torque": "N m"}
CONTACT_UNITS = {"body_i": "1", "body_j": "1", "key": "1", "side": "1", "vertex": "1", "other": "1",
                 "feat_start": "1", "feat_stop": "1", "kind": "1", "fn": "N", "ft": "N", "overlap": "m",
                 "point": "m", "normal": "1", "force": "N", "diss_normal": "J", "diss_friction": "J", "gap_ref": "m",
                 "added_handover": "J", "material": "1", "fn_applied": "N", "overlap_prev": "m"}


class RunError(Exception):
    """A run could not start or go on; the message says why (exit status 2 for input errors)."""

    def __init__(self, message: str, exit_code: int = 2):
        super().__init__(message)
        self.exit_code = exit_code


@dataclass
class Schedule:
    dt: float
    total_steps: int
    snapshot_steps: int
    checkpoint_steps: int

    @classmethod
    def of(cls, model: Model) -> "Schedule":
        sc = model.scenario
        dt = model.time_step.dt
        total = max(1, int(math.ceil(sc.simulation.duration / dt - 1e-9)))
        snap = max(1, int(round(sc.output.snapshot_every / dt)))
        ckpt = max(snap, int(round(sc.output.checkpoint_every / (snap * dt))) * snap)
        return cls(dt=dt, total_steps=total, snapshot_steps=snap, checkpoint_steps=ckpt)


#: the per-body snapshot fields a scenario may ask for (output.fields): row shape per body,
#: dtype, units, description.  Only the fields asked for are gathered (docs/physics.md).
SNAPSHOT_FIELD_SPECS = {
    "position": ((3,), "f8", "m", "centre of mass of each free body (world frame)"),
    "orientation": ((4,), "f8", "1", "unit quaternion [w, x, y, z] turning body (principal) axes into world axes"),
    "velocity": ((3,), "f8", "m/s", "velocity of the centre of mass"),
    "angular_velocity": ((3,), "f8", "rad/s", "angular velocity (world frame)"),
    "contact_force": ((3,), "f8", "N", "sum of the contact forces on the body (world frame; gravity not included)"),
    "contact_torque": ((3,), "f8", "N m", "sum of the contact torques about the centre of mass (world frame)"),
    "coordination": ((), "i4", "1", "number of bodies and supports the body touches"),
}


#: the snapshot fields that are state arrays (the rest are computed: coordination)
_STATE_OF_FIELD = {"position": "pos", "orientation": "quat", "velocity": "vel", "angular_velocity": "angvel",
                   "contact_force": "force", "contact_torque": "torque"}


def snapshot_fields(sim: Simulation, fields) -> dict:
    """The per-body snapshot fields named in `fields`, gathered from the state (copies)."""
    n = sim.model.nfree
    out = {}
    for name in fields:
        if name == "coordination":
            out[name] = sim.coordination()
        else:
            out[name] = getattr(sim.state, _STATE_OF_FIELD[name])[:n].copy()
    return out


def series_specs(model: Model) -> dict:
    n = model.nfree
    snapshots = {"time": SeriesSpec((), "f8", "s", "simulated time")}
    for name in model.scenario.output.fields:
        shape, dtype, units, desc = SNAPSHOT_FIELD_SPECS[name]
        snapshots[name] = SeriesSpec((n,) + shape, dtype, units, desc)
    energy = {"time": SeriesSpec((), "f8", "s", "simulated time")}
    for name, desc in ENERGY_TERMS.items():
        energy[name] = SeriesSpec((), "f8", "J", desc)
    contacts = {"time": SeriesSpec((), "f8", "s", "simulated time")}
    for name, desc in CONTACT_COUNTS.items():
        contacts[name] = SeriesSpec((), "i8", "1", desc)
    contacts["max_overlap"] = SeriesSpec((), "f8", "m", "largest overlap of any contact")
    reference = {
        "time": SeriesSpec((), "f8", "s", "simulated time at which the reference energies were evaluated"),
        "step": SeriesSpec((), "i8", "1", "step at which the reference energies were evaluated"),
        "first_row_step": SeriesSpec((), "i8", "1", "the /energy rows of this step and later (up to the "
                                     "next reference) close against this reference"),
        "stage": SeriesSpec((), "i8", "1", "index of the stage whose start (or t = 0) set the reference"),
    }
    for name, desc in ENERGY_TERMS.items():
        reference[name] = SeriesSpec((), "f8", "J", desc + ", at the reference instant")
    return {"snapshots": snapshots, "energy": energy, "contacts": contacts, "stages": stage_series_specs(),
            "energy_reference": reference}


def _string_list(names) -> str:
    """Names stored as one newline-separated string (one name a line)."""
    return "\n".join(str(x) for x in names)


def model_datasets(model: Model) -> tuple[dict, dict]:
    """The model as stored in /model (groups of datasets) and their units."""
    geo = model.geometry
    n = model.nfree
    bodies = {
        "name": _string_list(model.body_names[:n]),
        "shape": _string_list(model.body_shape[:n]),
        "material": _string_list([model.material_names[m] for m in geo.material[:n]]),
        "mass": geo.mass[:n].copy(),
        "principal_inertia": geo.inertia[:n].copy(),
        "radius": geo.radius[:n].copy(),
        "initial_position": model.initial["pos"][:n].copy(),
        "initial_orientation": model.initial["quat"][:n].copy(),
    }
    supports = {
        "name": _string_list(model.body_names[n:]),
        "material": _string_list([model.material_names[m] for m in geo.material[n:]]),
        "position": model.initial["pos"][n:].copy(),
        "orientation": model.initial["quat"][n:].copy(),
        "radius": geo.radius[n:].copy(),
    }
    features = _stored_features(geo)
    mats = {
        "name": _string_list(model.material_names),
        "density": np.array([model.scenario.materials[m].density for m in model.material_names]),
    }
    law = {"kn": model.law.kn, "en2": model.law.en2, "kt": model.law.kt, "mu": model.law.mu,
           "collide": model.law.collide}
    ts = model.time_step
    step = {"dt": float(ts.dt), "critical": float(ts.critical) if math.isfinite(ts.critical) else -1.0,
            # simulation.gravity, not model.gravity (which the current stage may have changed;
            # each stage's gravity is in the stored scenario text, [[stages]] gravity)
            "skin": float(model.skin), "gravity": np.asarray(model.scenario.simulation.gravity, float).copy()}
    groups = {"bodies": bodies, "supports": supports, "features": features, "materials": mats,
              "interactions": law, "time_step": step}
    units = {
        "bodies/name": "1", "bodies/shape": "1", "bodies/material": "1", "bodies/mass": "kg",
        "bodies/principal_inertia": "kg m2", "bodies/radius": "m", "bodies/initial_position": "m",
        "bodies/initial_orientation": "1", "supports/name": "1", "supports/material": "1",
        "supports/position": "m", "supports/orientation": "1", "supports/radius": "m",
        "features/vert_start": "1", "features/vertices": "m", "features/edge_start": "1",
        "features/edges": "1", "features/face_start": "1", "features/face_offsets": "1",
        "features/face_vertex": "1", "features/face_normals": "1", "materials/name": "1",
        "materials/density": "kg/m3", "interactions/kn": "N/m", "interactions/en2": "1",
        "interactions/kt": "N/m", "interactions/mu": "1", "interactions/collide": "1", "time_step/dt": "s",
        "time_step/critical": "s", "time_step/skin": "m", "time_step/gravity": "m/s2",
    }
    return groups, units


def _stored_features(geo) -> dict:
    """The bodies' features for the run file (model.Geometry's CSR arrays), a terrain
    surface's left empty: its triangles are stored once, in /terrain (store.py)."""
    keep = np.asarray(geo.body_mesh) < 0
    if np.all(keep):
        return {"vert_start": geo.vert_start, "vertices": geo.body_vertices, "edge_start": geo.edge_start,
                "edges": geo.edges, "face_start": geo.face_start, "face_offsets": geo.face_offsets,
                "face_vertex": geo.face_vertex, "face_normals": geo.body_normals}
    nb = keep.shape[0]

    def ranges(start):
        idx = [np.arange(start[b], start[b + 1]) for b in range(nb) if keep[b]]
        counts = np.array([start[b + 1] - start[b] if keep[b] else 0 for b in range(nb)], np.int64)
        return (np.concatenate(idx) if idx else np.zeros(0, np.int64)), np.concatenate([[0], np.cumsum(counts)])
    v_idx, vert_start = ranges(geo.vert_start)
    e_idx, edge_start = ranges(geo.edge_start)
    f_idx, face_start = ranges(geo.face_start)
    new_vertex = np.full(geo.body_vertices.shape[0], -1, np.int64)
    new_vertex[v_idx] = np.arange(v_idx.shape[0])
    sizes = np.diff(geo.face_offsets)[f_idx]
    loops = (np.concatenate([geo.face_vertex[geo.face_offsets[f]:geo.face_offsets[f + 1]] for f in f_idx])
             if f_idx.shape[0] else np.zeros(0, np.int64))
    return {"vert_start": vert_start.astype(np.int64), "vertices": geo.body_vertices[v_idx],
            "edge_start": edge_start.astype(np.int64), "edges": new_vertex[geo.edges[e_idx]].reshape(-1, 2),
            "face_start": face_start.astype(np.int64),
            "face_offsets": np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
            "face_vertex": new_vertex[loops].astype(np.int64), "face_normals": geo.body_normals[f_idx]}


class Rows:
    """Series rows gathered between two commits."""

    def __init__(self):
        self.snapshots, self.energy, self.contacts, self.stages = [], [], [], []
        self.energy_reference = []

    def record_reference(self, sim: Simulation, step: int, first_row_step: int, stage: int) -> None:
        """A new reference of the energy budget (sim.initial_energy, taken at `step`): the
        /energy rows from first_row_step on close against it (docs/physics.md)."""
        e = sim.initial_energy
        row = {"time": step * sim.dt, "step": int(step), "first_row_step": int(first_row_step), "stage": int(stage)}
        row.update({k: e[k] for k in ENERGY_TERMS})
        self.energy_reference.append(row)

    def record(self, sim: Simulation) -> None:
        t = sim.time
        row = {"time": t}
        row.update(snapshot_fields(sim, sim.model.scenario.output.fields))
        self.snapshots.append(row)
        e = sim.energies()
        row = {"time": t}
        row.update({k: e[k] for k in ENERGY_TERMS})
        self.energy.append(row)
        c = sim.contact_counts()
        crow = {"time": t}
        crow.update(c)
        self.contacts.append(crow)

    def take(self, specs: dict) -> dict:
        out = {}
        for group, rows in (("snapshots", self.snapshots), ("energy", self.energy), ("contacts", self.contacts),
                            ("stages", self.stages), ("energy_reference", self.energy_reference)):
            if group not in specs:
                continue
            out[group] = {}
            for name, spec in specs[group].items():
                if rows:
                    out[group][name] = np.array([r[name] for r in rows], dtype=spec.dtype)
                else:
                    out[group][name] = np.zeros((0,) + tuple(spec.row_shape), dtype=spec.dtype)
        self.snapshots, self.energy, self.contacts, self.stages = [], [], [], []
        self.energy_reference = []
        return out


def checkpoint_units() -> dict:
    units = {name: STATE_UNITS[name] for name in STATE_FIELDS}
    units.update({"contact_" + k: CONTACT_UNITS[k] for k in CONTACT_FIELDS})
    units.update({"feature_type": "1", "feature_index": "1", "feature_index_space": "1", "ref_pos": "m", "ref_quat": "1", "travel": "m", "body_skin": "m", "active": "1",
                  "counts": "1", "energy_acc": "J",
                  "initial_energy": "J", "energy_guard_min": "J", "step": "1", "time": "s", "dt": "s"})
    units.update(STAGE_CHECKPOINT_UNITS)
    return units


class _Interrupt:
    """SIGINT/SIGTERM set a flag; the loop checkpoints within at most 20000 steps or 1e6 body-steps."""

    def __init__(self):
        self.requested = None
        self._old = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, self._handler)
            except ValueError:  # not the main thread
                pass
        return self

    def _handler(self, signum, frame):
        if self.requested is not None:  # second signal: give up at once
            raise KeyboardInterrupt
        self.requested = signal.Signals(signum).name

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)


class Progress:
    """One line on stderr: simulated time, wall time, steps/s, ETA (refreshed twice a second).

    While an ``until = "rest"`` stage runs, its end cannot be foreseen: ``rest`` holds
    (kinetic energy at the last snapshot, the rest threshold) and the line shows them
    in place of an ETA to the stage's max_duration."""

    interval = 0.5     # s of wall time between two redraws

    def __init__(self, quiet: bool, total_steps: int, dt: float, first_step: int, stream=None):
        self.quiet = quiet
        self.label = ""
        self.total = total_steps
        self.dt = dt
        self.stream = stream or sys.stderr
        self.start_wall = _time.perf_counter()
        self.start_step = first_step
        self.last = self.start_wall
        self.rest: tuple[float, float] | None = None

    def update(self, step: int, force: bool = False) -> None:
        if self.quiet:
            return
        now = _time.perf_counter()
        if not force and now - self.last < self.interval:
            return
        self.last = now
        wall = now - self.start_wall
        rate = (step - self.start_step) / wall if wall > 0 else 0.0
        if self.rest is not None:
            ke, rest_ke = self.rest
            tail = f"kinetic {ke:9.3g} J, rest below {rest_ke:.3g} J"
            span = f"max {self.total * self.dt:.4f} s"
        else:
            tail = "ETA " + (f"{(self.total - step) / rate:7.1f} s" if rate > 0 else "      ?  ")
            span = f"/ {self.total * self.dt:.4f} s"
        self.stream.write(f"\r {self.label} t = {step * self.dt:.4f} {span}   wall {wall:7.1f} s   "
                          f"{rate:9.0f} steps/s   {tail} ")
        self.stream.flush()

    def close(self) -> None:
        if not self.quiet:
            self.stream.write("\n")
            self.stream.flush()


@dataclass
class RunResult:
    path: Path
    status: str
    steps: int
    time: float
    wall: float
    message: str = ""


def run_scenario(scenario, output: Path | str | None = None, *, resume: bool = False, overwrite: bool = False,
                 quiet: bool = False, allow_unstable_dt: bool | None = None, stop_after_steps: int | None = None,
                 model: Model | None = None, reuse_packings: bool = True, stream=None) -> RunResult:
    """Run (or resume) a scenario into an HDF5 run file, stage after stage.

    stop_after_steps: stop (as if interrupted) once this many steps are done;
    used by tests to produce an interrupted run.  reuse_packings: load the state
    saved by a stage's save_state when its key matches (see dembox/stages.py).
    Notices (reused packings, stages capped by max_duration, the first run's kernel
    compilation unless quiet) go to `stream` (default sys.stderr).
    """
    from contextlib import nullcontext

    from .engine.compile_notice import announce_compilation
    with nullcontext() if quiet else announce_compilation(stream):
        return _run_scenario(scenario, output, resume=resume, overwrite=overwrite, quiet=quiet,
                             allow_unstable_dt=allow_unstable_dt, stop_after_steps=stop_after_steps, model=model,
                             reuse_packings=reuse_packings, stream=stream)


def _run_scenario(scenario, output, *, resume, overwrite, quiet, allow_unstable_dt, stop_after_steps, model,
                  reuse_packings, stream) -> RunResult:
    from .engine.simulation import Simulation
    from .model import TimeStepError
    from .scenario import ScenarioError
    session_start = _time.perf_counter()
    path = Path(output if output is not None else scenario.output.file)
    allow = scenario.simulation.allow_unstable_dt if allow_unstable_dt is None else allow_unstable_dt
    try:
        if model is None:
            model = build_model(scenario, allow_unstable_dt=allow)
        model.time_step.check(allow)            # a model built elsewhere: this run's choice
    except (TimeStepError, ScenarioError) as exc:
        raise RunError(str(exc)) from exc
    plan = plan_stages(scenario, model)
    sched = Schedule.of(model)
    specs = series_specs(model)
    sim = Simulation(model)
    runner = StageRunner(scenario, model, sim, plan, sched.snapshot_steps, stream=stream)
    rows = Rows()
    ckpt_units = checkpoint_units()

    def checkpoint() -> dict:
        ck = sim.checkpoint()
        ck.update(runner.checkpoint_entries())
        return ck

    def wall_time() -> dict:
        """Run-file attribute: the wall time (s) of the computation up to the checkpoint being
        committed, summed over the sessions (dembox run, --resume) that made the file."""
        return {"wall_time": wall_before + (_time.perf_counter() - session_start)}

    if resume:
        try:
            store = RunStore.open_resume(path, scenario_hash=scenario.canonical_hash)
        except StoreError as exc:
            raise RunError(str(exc)) from exc
        _check_terrains(path, model)            # before the file is touched (truncate)
        store.truncate_to_checkpoint()
        with read_run(path) as before:
            # the computation the file holds so far (what a killed session did after its
            # last checkpoint was lost, and is not counted)
            wall_before = float(before.attrs.get("wall_time", 0.0))
        specs = {g: v for g, v in specs.items() if g in store.series_specs}   # files made before stages
        ck = store.load_checkpoint()
        sim.restore(ck)
        if sim.dt != sched.dt:
            raise RunError(f"{path}: the checkpoint was made with dt = {sim.dt}, the scenario now gives {sched.dt}")
        if "stage_index" in ck:
            runner.restore(ck)
    else:
        wall_before = 0.0
        if path.exists() and not overwrite:
            raise RunError(f"{path}: the output file exists; pass --overwrite to replace it or --resume to continue it")
        reused = _reuse_packing(scenario, model, sim, runner) if reuse_packings else None
        overlap_attrs = {}
        if reused is None:
            runner.begin_first()
            overlap_attrs = _check_initial_overlaps(model, sim, runner)
        groups, units = model_datasets(model)
        attrs = {"total_steps": runner.planned_total(), "dt": sched.dt, "source": str(scenario.source),
                 "stage_names": _string_list(p.name for p in plan),
                 "stage_reasons": "0 duration, 1 rest, 2 max_duration"}
        attrs.update(runner.attrs())
        attrs.update(_initial_fill_attrs(scenario, model))
        attrs.update(overlap_attrs)
        if reused is not None:
            attrs["reused_packing"] = reused
            attrs.update(_fill_attrs_from_records(scenario, plan, runner.records))
        try:
            store = RunStore.create(path, scenario_text=scenario.text, scenario_hash=scenario.canonical_hash,
                                    title=scenario.title, model=groups, model_units=units, series=specs,
                                    attrs=attrs, overwrite=overwrite,
                                    terrains=getattr(model, "terrains", ()))
        except StoreError as exc:
            raise RunError(str(exc)) from exc
        rows.record(sim)
        ref_step, ref_stage = runner.reference_start(current_begun=reused is None)
        rows.record_reference(sim, ref_step, sim.step, ref_stage)
        if reused is not None and not runner.finished:
            # after the first row: the row is the packing's state
            if runner.begin(runner.index):
                rows.record_reference(sim, sim.step, sim.step + 1, runner.index)
        rows.stages.extend(runner.stage_row(r) for r in runner.records)
        store.commit(rows.take(specs), checkpoint(), ckpt_units, status="running", attrs=wall_time())
    progress = Progress(quiet, runner.planned_total(), sched.dt, sim.step, stream=stream)
    # about 1e6 body-steps (a second or less) between two looks at the interruption flag
    slice_steps = max(64, min(20_000, 1_000_000 // max(1, model.nfree)))
    runner.progress_shown = not quiet
    wall0 = _time.perf_counter()
    status, message = "complete", ""
    pending_attrs = {}      # run-file attributes waiting for the next commit
    with _Interrupt() as interrupt:
        try:
            while not runner.finished:
                progress.label = f"[{runner.current.name}]" if runner.staged else ""
                target = min(runner.boundary_step(),
                             (sim.step // sched.snapshot_steps + 1) * sched.snapshot_steps)
                if stop_after_steps is not None:
                    target = min(target, max(stop_after_steps, sim.step + 1))
                # in slices, so that an interruption is served within about a second of wall
                # time even for large scenes (slicing changes nothing: advance(a + b) is
                # bit-identical to advance(a); advance(b))
                # (interrupted between snapshots, the checkpoint is taken off the snapshot grid:
                # the resumed run goes on from that step to the next snapshot)
                while sim.step < target and interrupt.requested is None:
                    sim.advance(min(target - sim.step, slice_steps))
                pending_attrs.update(_report_left_domain(model, sim, runner) or {})
                reason = runner.check_end()
                on_snapshot = sim.step % sched.snapshot_steps == 0 or reason is not None
                if on_snapshot:
                    rows.record(sim)
                    sim.check_energy()
                attrs = None
                if reason is not None:
                    attrs = _end_stage(scenario, model, sim, runner, reason, rows, checkpoint)
                    progress.total = runner.planned_total()
                progress.rest = runner.rest_progress()
                progress.update(sim.step)
                stopping = interrupt.requested is not None or (
                    stop_after_steps is not None and sim.step >= stop_after_steps)
                done = runner.finished
                if sim.step % sched.checkpoint_steps == 0 or reason is not None or done or stopping:
                    if pending_attrs:
                        attrs = dict(pending_attrs, **(attrs or {}))
                        pending_attrs = {}
                    attrs = dict(attrs or {}, **wall_time())
                    store.commit(rows.take(specs), checkpoint(), ckpt_units,
                                 status="complete" if done else ("interrupted" if stopping else "running"),
                                 attrs=attrs)
                if stopping and not done:
                    status = "interrupted"
                    message = (f"interrupted ({interrupt.requested or 'stop requested'}) at t = {sim.time:.6g} s; "
                               f"checkpoint written, continue with --resume")
                    break
        except EngineError as exc:
            # keep the last good checkpoint; the series rows since then are dropped with the bad state
            store.commit(None, None, None, status="failed", attrs={"failure": str(exc)})
            progress.close()
            raise RunError(f"run stopped: {exc}; the last checkpoint in {path} is still usable",
                           exit_code=3) from exc
    progress.update(sim.step, force=True)
    progress.close()
    gone = sim.left_domain
    if gone.size:
        runner.notice(f"warning: {gone.size} of the {model.nfree} free bodies left the domain during the run "
                      f"and flew freely from then on (run-file attributes bodies_left_domain, "
                      f"bodies_left_domain_names; docs/physics.md)")
    if status == "complete":
        store.finish("complete", attrs={"wall_time_last_session": _time.perf_counter() - wall0, **wall_time()})
    return RunResult(path=path, status=status, steps=sim.step, time=sim.time,
                     wall=_time.perf_counter() - wall0, message=message)


def _check_terrains(path: Path, model: Model) -> None:
    """Refuse to resume a run whose terrain files changed since it started (the scenario's
    hash covers the text of the scenario, not the bytes of the files it names): the terrain
    surfaces stored in the run file (docs/store.md, "Terrain") must be those of the model,
    name for name and sha256 for sha256.  Files written before terrains were stored hold
    none and are resumed when the model has none either."""
    terrains = tuple(getattr(model, "terrains", ()) or ())
    with read_run(path) as run:
        stored = dict(run.terrain_sha256)
    now = {t.name: t.sha256 for t in terrains}
    if list(stored) != list(now) or any(stored[n] != now[n] for n in now):
        changed = sorted(n for n in set(stored) | set(now) if stored.get(n) != now.get(n))
        raise RunError(f"{path}: the terrain changed since the run started ({', '.join(changed)}: the run file "
                       f"holds other terrain surfaces than the scenario's files give now, sha256 of the files "
                       f"read); start a new run (or restore the original terrain files) instead of resuming")


def start_overlaps(scenario, model: Model):
    """The overlaps of the scenario's first state, as a fresh `dembox run` finds them (the
    first stage's supports taken out): an OverlapReport (dembox/overlaps.py).  For
    `dembox check`."""
    import io
    from .overlaps import initial_overlaps
    sim = Simulation(model)
    plan = plan_stages(scenario, model)
    StageRunner(scenario, model, sim, plan, Schedule.of(model).snapshot_steps, stream=io.StringIO()).begin_first()
    return initial_overlaps(sim)


def _check_initial_overlaps(model, sim, runner) -> dict:
    """Refuse cores that intersect at the start (RunError, exit status 2, before the run
    file is made); report shallow overlaps (dembox/overlaps.py).  Returns run-file attributes."""
    from .overlaps import SHALLOW_REPORT, initial_overlaps, intersection_message, shallow_message
    rep = initial_overlaps(sim)
    if rep.intersecting:
        raise RunError(intersection_message(model, rep))
    if rep.shallow_max_ratio <= SHALLOW_REPORT:
        return {}
    runner.notice(shallow_message(model, rep))
    return {"initial_overlap_count": rep.shallow_count, "initial_overlap_max": rep.shallow_max,
            "initial_overlap_energy": rep.shallow_energy}


def _report_left_domain(model, sim, runner) -> dict | None:
    """A notice for the free bodies found out of the domain since the last look
    (Simulation.mark_left_domain); the run-file attributes that count them (None: no news)."""
    from .overlaps import body_label
    news = sim.take_left_domain()
    if not news:
        return None
    shown = ", ".join(f"{body_label(model, b)} at t = {t:.6g} s" for b, t in news[:5])
    more = f" and {len(news) - 5} more" if len(news) > 5 else ""
    gone = sim.left_domain
    runner.notice(f"warning: left the domain: {shown}{more} (beyond every support by more than "
                  f"{sim.left_domain_margin():.3g} m and moving away: under gravity, below the lowest support "
                  f"and falling); no contact from now on, free flight; {gone.size} of the {model.nfree} "
                  "free bodies out of the domain (docs/physics.md)")
    return {"bodies_left_domain": int(gone.size),
            "bodies_left_domain_names": _string_list(model.body_names[b] for b in gone)}


def _fill_attr_values(prefix: str, m: dict) -> dict:
    return {f"{prefix}_bulk_density": float(m["bulk_density"]), f"{prefix}_height": float(m["height"]),
            f"{prefix}_volume": float(m["volume"]), f"{prefix}_mass": float(m["mass"]),
            f"{prefix}_count": int(m["count"])}


def _initial_fill_attrs(scenario, model) -> dict:
    from .fills import measure_scenario_fill
    out = {}
    for pf in model.fills:
        m = measure_scenario_fill(scenario, pf, own=model.shapes)
        out.update(_fill_attr_values(f"fill_{pf.spec.name}_initial", m))
    return out


def _fill_attrs_from_records(scenario, plan, records) -> dict:
    """The fill attributes _end_stage wrote for these finished stages (a reused packing)."""
    attrs = {}
    for rec in records:
        k = rec["index"]
        nxt = plan[k + 1].spec if k + 1 < len(plan) else None
        for f in scenario.fills:
            m = rec.get("fills", {}).get(f.name)
            if m is None:
                continue
            walls = {w.name for w in scenario.supports if w.container == f.container}
            if nxt is None or any(n in walls for n in nxt.remove):
                attrs.update(_fill_attr_values(f"fill_{f.name}", m))
                attrs[f"fill_{f.name}_stage"] = rec["name"]
    return attrs


def _end_stage(scenario, model, sim, runner, reason, rows, checkpoint) -> dict:
    """Close the current stage: its record, fill measures, packing; start the next one.

    Returns the run-file attributes to commit with the stage boundary."""
    from .fills import fill_measures_from_state
    k = runner.index
    measures = {}
    attrs = {}
    if scenario.fills:
        nfree = model.nfree
        all_m = fill_measures_from_state(scenario, model, sim.state.pos[:nfree], sim.state.quat[:nfree])
        nxt = runner.plan[k + 1].spec if k + 1 < len(runner.plan) else None
        for f in scenario.fills:
            walls = {w.name for w in scenario.supports if w.container == f.container}
            intact = not any(n in walls for p in runner.plan[: k + 1] for n in p.spec.remove)
            if not intact:
                continue
            measures[f.name] = all_m[f.name]
            # the packing as it sits in its container just before the container opens
            opens = nxt is None or any(n in walls for n in nxt.remove)
            if opens:
                attrs.update(_fill_attr_values(f"fill_{f.name}", all_m[f.name]))
                attrs[f"fill_{f.name}_stage"] = runner.current.name
    rec = runner.end(reason, measures)
    rows.stages.append(runner.stage_row(rec))
    spec = runner.current.spec
    runner.index = k + 1          # stage k done; k + 1 not begun (the state a packing holds)
    if spec.save_state:
        _save_packing(scenario, model, sim, runner, k, checkpoint)
    if k + 1 < len(runner.plan):
        if runner.begin(k + 1):
            # the row of this step was recorded with the previous stage's gravity and law
            rows.record_reference(sim, sim.step, sim.step + 1, k + 1)
    attrs.update(runner.attrs())
    return attrs


def _packing_meta(scenario, model, sim, runner, k) -> dict:
    from . import PHYSICS_VERSION, __version__
    return {"scenario_source": str(scenario.source), "scenario_title": scenario.title,
            "stage": runner.plan[k].name, "stage_index": int(k), "step": int(sim.step),
            "time": float(sim.time), "dt": float(sim.dt), "nbody": int(model.nbody),
            "nfree": int(model.nfree), "body_names_sha256": _names_hash(model),
            "dembox_version": __version__, "physics_version": int(PHYSICS_VERSION),
            "created": _time.strftime("%Y-%m-%dT%H:%M:%SZ", _time.gmtime())}


def _names_hash(model) -> str:
    import hashlib
    return hashlib.sha256("\n".join(model.body_names).encode("utf-8")).hexdigest()


def _save_packing(scenario, model, sim, runner, k, checkpoint) -> None:
    spec = runner.plan[k].spec
    key = packing_key(scenario, model, k)
    target = Path(spec.save_state)
    try:
        save_packing(target, key, checkpoint(), _packing_meta(scenario, model, sim, runner, k))
    except OSError as exc:
        runner.notice(f"warning: could not save the packing of stage '{spec.name}' to {target}: {exc}")
        return
    runner.notice(f"saved packing {target} (state after stage '{spec.name}', key {key[:12]})")


def _reuse_packing(scenario, model, sim, runner) -> str | None:
    """Load the latest saved packing whose key matches; returns its file name, or None."""
    plan = runner.plan
    for k in range(len(plan) - 1, -1, -1):
        spec = plan[k].spec
        if not spec.save_state:
            continue
        target = Path(spec.save_state)
        if not target.exists():
            continue
        key = packing_key(scenario, model, k)
        try:
            found = load_packing(target, key)
        except (OSError, ValueError, KeyError) as exc:
            runner.notice(f"packing {target} cannot be read ({exc}); computing the stages up to '{spec.name}'")
            continue
        if found is None:
            runner.notice(f"packing {target} holds no state for this scenario up to stage '{spec.name}' "
                          f"(key {key[:12]}); computing it")
            continue
        ck, meta = found
        if (int(meta.get("nbody", -1)) != model.nbody or meta.get("body_names_sha256") != _names_hash(model)
                or float(meta.get("dt", -1.0)) != sim.dt):
            runner.notice(f"packing {target} (key {key[:12]}) does not fit this model; computing it")
            continue
        sim.restore(ck)
        runner.restore(ck, begun=False)     # the caller begins the next stage
        runner.notice(f"reused packing {target} (state after stage '{spec.name}' at t = {sim.time:.6g} s, "
                      f"key {key[:12]})")
        return str(target)
    return None
