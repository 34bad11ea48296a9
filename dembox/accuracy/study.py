"""`dembox study dt` / `dembox study kn`: a scenario at several time steps or stiffnesses, the error
of each run's answer against a reference and the wall time it cost (docs/accuracy.md).

    plan = plan_study("dt", "scenarios/accuracy/impact_sphere.toml", "0.02,0.1,0.5", mode="fraction",
                      runs_dir="impact_runs")
    with Study(cache, workers=1) as study:
        results = study.map(accuracy_task, payloads(plan), label="runs")
    ds = collect(plan, results)

Every run is one task (``accuracy_task``): the scenario with the value set, run to its end
into ``<runs>/<hash>.h5`` (hash: the canonical hash of that scenario), its answer measured
(``dembox.accuracy.measures``); the wall time and the process CPU time are those of
``run_scenario`` alone, measured inside the task after a one-step warm-up (loading the
compiled kernels), so neither the cluster, the model building nor the analysis count.
"""
from __future__ import annotations

import copy
import math
import os
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tomli_w

from ..calibration.errors import InputError
from ..calibration.sweep import set_path
from ..scenario import ScenarioError, parse_scenario
from . import measures as M

#: the swept quantity of each mode: option, units, long name
MODES = {
    "dt": ("--dt", "s", "simulation.dt, the time step given in seconds"),
    "fraction": ("--dt-fraction", "1", "simulation.dt_safety with dt = \"auto\": the fraction of the critical "
                                       "step"),
    "kn": ("--kn", "N m-1", "kn of the contact laws (normal loading stiffness)"),
}
ERROR_UNITS = {"restitution": "1", "trajectory": "m", "deposit": "1"}
ERROR_NAMES = {
    "restitution": "relative error of the energetic restitution: |e - e_ref| / e_ref",
    "trajectory": "RMS distance of the body's corners to those of the reference run over the window after "
                  "the impact (E2-type)",
    "deposit": "RMS over R, L, W, H, X_CM, phi_CM, phi_app of the relative differences to the reference run "
               "|m - m_ref| / |m_ref|",
}
#: part of every task's cache key: a new version of what the task returns is computed again
TASK_VERSION = 1
TIMING_NOTE = ("wall_time and cpu_time are those of the simulation alone (run_scenario inside the task, "
               "after a one-step warm-up); they are comparable between runs only with one worker (--workers 1) "
               "and an otherwise idle machine; a result taken from the cache keeps the times of its first "
               "computation")


@dataclass
class RunSpec:
    value: float              # the swept value as given (s, fraction or N/m)
    seed: int                 # simulation.seed of the run
    text: str                 # the run's scenario (TOML)
    path: str                 # its run file
    dt: float                 # s, the time step the run will use
    critical: float           # s, the smallest critical step of its stages
    role: str = "study"       # "study" or "seed"


@dataclass
class StudyPlan:
    study: str                # "dt" or "kn"
    mode: str                 # "dt", "fraction" or "kn"
    scenario_path: str
    title: str
    measure: str
    measure_auto: bool
    runs: list                # RunSpec of the swept values (coarse to fine, soft to stiff)
    reference: int | None     # index of the reference run; None: the analytic value
    analytic: float | None    # the analytic value (restitution: en2)
    reference_text: str
    seed_runs: list = field(default_factory=list)
    seeds: list = field(default_factory=list)
    seeds_at: int | None = None
    window: float = 0.1
    pair: tuple | None = None
    threads: int = 1
    runs_dir: str = ""

    @property
    def option(self) -> str:
        return MODES[self.mode][0]

    @property
    def values(self) -> list:
        return [r.value for r in self.runs]


# --------------------------------------------------------------------------- option parsing
def parse_list(text: str, option: str, *, integer: bool = False, what: str = "positive numbers") -> list:
    """'0.1,0.2, 5e-3' -> [0.1, 0.2, 0.005]; InputError naming the option otherwise."""
    expected = f"a comma-separated list of {what}"
    if text is None or not str(text).strip():
        raise InputError(option, expected, "nothing")
    out = []
    for item in str(text).split(","):
        s = item.strip()
        try:
            v = int(s) if integer else float(s)
        except ValueError:
            raise InputError(option, expected, f"{s!r} in {text!r}") from None
        if not integer and not math.isfinite(v):
            raise InputError(option, expected, f"{s!r} in {text!r}")
        out.append(v)
    if len(set(out)) != len(out):
        raise InputError(option, f"{expected}, each once", f"a value twice in {text!r}")
    return out


def _gravity_free(sc) -> bool:
    return all(not any(g != 0.0 for g in st.gravity) for st in sc.run_stages())


def auto_measure(sc) -> str:
    """deposit for several bodies or a fill; one body: restitution without gravity, trajectory with it."""
    if sc.free_body_count > 1 or sc.fills:
        return "deposit"
    return "restitution" if _gravity_free(sc) else "trajectory"


def analytic_restitution(sc) -> float | None:
    """en2 of the one contact law body 0 can use (with the supports), when it is unique and no stage
    changes it; else None (no analytic value)."""
    if sc.free_body_count != 1:
        return None
    m = sc.bodies[0].material if sc.bodies else sc.fills[0].material
    pairs = {tuple(sorted((m, s.material))) for s in sc.supports}
    if not pairs:
        return None
    values = set()
    for a, b in pairs:
        it = sc.interaction(a, b)
        if it is None:
            return None
        values.add(float(it.en2))
        for st in sc.run_stages():
            for si in st.interactions:
                if si.involves(a, b) and float(si.en2) != float(it.en2):
                    return None
    return values.pop() if len(values) == 1 else None


def _set_kn(doc: dict, value: float, pair) -> int:
    """kn of every interaction (or of `pair`'s) and of every stage override that sets kn; returns how many."""
    n = 0
    want = None if pair is None else sorted(pair)
    for it in doc.get("interactions", []):
        if want is None or sorted(it.get("pair", [])) == want:
            it["kn"] = float(value)
            n += 1
    for st in doc.get("stages", []):
        for it in st.get("interactions", []):
            if "kn" in it and (want is None or sorted(it.get("pair", [])) == want):
                it["kn"] = float(value)
    return n


def _run_document(base: dict, mode: str, value: float, seed: int | None, pair, runs_dir: Path) -> tuple[dict, str]:
    from ..scenario import canonical_hash
    doc = copy.deepcopy(base)
    if mode == "dt":
        set_path(doc, "simulation.dt", float(value))
    elif mode == "fraction":
        set_path(doc, "simulation.dt", "auto")
        set_path(doc, "simulation.dt_safety", float(value))
    else:
        _set_kn(doc, value, pair)
    if seed is not None:
        set_path(doc, "simulation.seed", int(seed))
    named = copy.deepcopy(doc)
    named["output"] = {k: v for k, v in named["output"].items() if k != "file"}
    for st in named.get("stages", []):
        st.pop("save_state", None)
    h = canonical_hash(named)[:20]
    path = runs_dir / f"{h}.h5"
    doc["output"]["file"] = str(path)
    for k, st in enumerate(doc.get("stages", [])):
        if "save_state" in st:
            st["save_state"] = str(runs_dir / f"{h}.stage{k}.h5")
    return doc, str(path)


def _check_run(doc: dict, option: str, value, source: str) -> tuple[str, float, float]:
    """The run's scenario text, dt and critical step; InputError naming the option when it cannot run."""
    from ..model import TimeStepError, build_model
    from ..shapes import ShapeError
    text = tomli_w.dumps(doc)
    try:
        sc = parse_scenario(text, source=source)
        model = build_model(sc)             # also places the fills: ScenarioError for one that cannot be made
    except ScenarioError as exc:
        raise InputError(option, f"values making a valid scenario ({exc.key}: expected {exc.expected})",
                         f"{value:g} ({exc.found})") from None
    except TimeStepError as exc:
        lim = exc.limit
        raise InputError(option, f"values giving a stable time step (at most the critical step "
                                 f"{lim.critical:.4g} s: {lim.detail})", f"{value:g}: dt = {exc.time_step.dt:.4g} s"
                         ) from None
    except (ShapeError, ValueError) as exc:
        raise InputError(option, "values making a scenario that can run", f"{value:g} ({exc})") from None
    return text, float(model.time_step.dt), float(model.time_step.critical)


def _match(values: list, v: float) -> int | None:
    for i, x in enumerate(values):
        if math.isclose(x, v, rel_tol=1e-9, abs_tol=0.0):
            return i
    return None


def plan_study(study: str, scenario_path, values_text: str, *, mode: str, measure: str | None = None,
               reference: str | None = None, seeds: str | None = None, seeds_at: str | None = None,
               window: float = 0.1, pair: str | None = None, runs_dir="runs", threads: int = 1) -> StudyPlan:
    """Check everything and lay the runs out (nothing is run or written).  Raises InputError or
    ScenarioError, each naming the option or the key at fault."""
    from ..scenario import load_scenario
    option = MODES[mode][0]
    source = str(scenario_path)
    try:
        base_sc = load_scenario(scenario_path)
    except OSError as exc:
        raise InputError("SCENARIO", "a readable scenario file", f"{source}: {exc.strerror or exc}") from None
    base = tomllib.loads(base_sc.text)
    what = {"dt": "time steps > 0 (s)", "fraction": "fractions of the critical step in (0, 1]",
            "kn": "stiffnesses > 0 (N/m)"}[mode]
    values = parse_list(values_text, option, what=what)
    for v in values:
        if not v > 0 or (mode == "fraction" and v > 1.0):
            raise InputError(option, f"a comma-separated list of {what}", f"{v:g}")
    if mode == "kn":
        values.sort()
    else:
        values.sort(reverse=True)          # coarse to fine
    pair_t = None
    if pair is not None:
        parts = [p.strip() for p in str(pair).split(",")]
        if len(parts) != 2 or not all(parts) or base_sc.interaction(*parts) is None:
            raise InputError("--pair", "two materials 'a,b' with an [[interactions]] entry",
                             repr(pair))
        pair_t = tuple(parts)
        if mode != "kn":
            raise InputError("--pair", "only with dembox study kn", repr(pair))
    auto = measure is None
    measure = measure or auto_measure(base_sc)
    if measure not in M.MEASURES:
        raise InputError("--measure", "one of " + ", ".join(M.MEASURES), repr(measure))
    if measure in ("restitution", "trajectory") and base_sc.free_body_count != 1:
        raise InputError("--measure", f"a scenario with one free body for the {measure} measure (or "
                                      "--measure deposit)", f"{base_sc.free_body_count} free bodies")
    if measure == "trajectory" and not {"velocity", "angular_velocity"} <= set(base_sc.output.fields):
        raise InputError("--measure", "output.fields with velocity and angular_velocity for the trajectory "
                                      "measure", ", ".join(base_sc.output.fields))
    if not window > 0:
        raise InputError("--window", "a duration > 0 (s)", f"{window:g}")
    # the reference
    analytic = analytic_restitution(base_sc) if measure == "restitution" else None
    ref_index = None
    if reference is not None and reference != "analytic":
        try:
            rv = float(reference)
        except ValueError:
            raise InputError("--reference", f"one of the values of {option}" +
                             (" or 'analytic'" if analytic is not None else ""), repr(reference)) from None
        ref_index = _match(values, rv)
        if ref_index is None:
            raise InputError("--reference", f"one of the values of {option} ({', '.join(f'{v:g}' for v in values)})",
                             f"{rv:g}")
        analytic = None
    elif reference == "analytic" and analytic is None:
        raise InputError("--reference", "a value of " + option + " (this scenario has no analytic value: "
                         + ("one body, one contact law with the supports, no stage changing en2"
                            if measure == "restitution" else f"the {measure} measure has none") + ")",
                         "'analytic'")
    if analytic is None and ref_index is None:
        ref_index = len(values) - 1         # the finest step, the stiffest contact
    if analytic is None and len(values) < 2:
        raise InputError(option, "at least 2 values (the reference run and one to compare)", f"{len(values)}")
    # the seed ensemble
    seed_list = []
    at = None
    if seeds is not None:
        if measure != "deposit":
            raise InputError("--seeds", "only with the deposit measure (the packing seed changes the fill)",
                             repr(seeds))
        seed_list = parse_list(seeds, "--seeds", integer=True, what="integers >= 0")
        if any(s < 0 for s in seed_list) or len(seed_list) < 2:
            raise InputError("--seeds", "a comma-separated list of at least 2 integers >= 0", repr(seeds))
        if not base_sc.fills or all("seed" in f for f in base.get("fills", [])):
            raise InputError("--seeds", "a scenario whose fills take simulation.seed (no fill, or every fill "
                                        "sets its own seed: the seed changes nothing)", repr(seeds))
        if seeds_at is None:
            at = ref_index
        else:
            try:
                at = _match(values, float(seeds_at))
            except ValueError:
                at = None
            if at is None:
                raise InputError("--seeds-at", f"one of the values of {option} ({', '.join(f'{v:g}' for v in values)})",
                                 repr(seeds_at))
    elif seeds_at is not None:
        raise InputError("--seeds-at", "only with --seeds", repr(seeds_at))
    # every run's scenario, checked
    runs_dir = Path(runs_dir).resolve()
    base_seed = int(base_sc.simulation.seed)
    runs = []
    for v in values:
        doc, path = _run_document(base, mode, v, None, pair_t, runs_dir)
        text, dt, crit = _check_run(doc, option, v, source)
        runs.append(RunSpec(value=v, seed=base_seed, text=text, path=path, dt=dt, critical=crit))
    seed_runs = []
    for s in seed_list:
        v = values[at]
        doc, path = _run_document(base, mode, v, s, pair_t, runs_dir)
        try:
            text, dt, crit = _check_run(doc, "--seeds", s, source)
        except InputError as exc:
            raise InputError("--seeds", exc.expected, exc.found) from None
        seed_runs.append(RunSpec(value=v, seed=s, text=text, path=path, dt=dt, critical=crit, role="seed"))
    if analytic is not None:
        ref_text = f"analytic: en2 = {analytic:g} (the energetic restitution of a normal impact as dt -> 0)"
    else:
        r = runs[ref_index]
        which = ("the finest run" if mode != "kn" else "the stiffest run") if ref_index == len(values) - 1 \
            else "the run chosen by --reference"
        ref_text = f"{which}: {option} {r.value:g} (dt = {r.dt:.4g} s)"
    return StudyPlan(study=study, mode=mode, scenario_path=source, title=base_sc.title, measure=measure,
                     measure_auto=auto, runs=runs, reference=ref_index, analytic=analytic, reference_text=ref_text,
                     seed_runs=seed_runs, seeds=seed_list, seeds_at=at, window=float(window), pair=pair_t,
                     threads=int(threads), runs_dir=str(runs_dir))


# --------------------------------------------------------------------------- the task
def payloads(plan: StudyPlan) -> list:
    """One JSON-ready payload per run: the study's runs, then the seed ensemble's."""
    return [{"scenario": r.text, "run": r.path, "source": plan.scenario_path, "measure": plan.measure,
             "threads": plan.threads, "task_version": TASK_VERSION} for r in plan.runs + plan.seed_runs]


class _StepTimer:
    """Wall time spent in Simulation.advance (the time stepping, without snapshots, checkpoints and
    files) while the block runs: the method is wrapped for that time, in this process only."""

    def __enter__(self):
        from ..engine.simulation import Simulation
        self.cls = Simulation
        self.original = Simulation.advance
        self.seconds = 0.0
        timer = self

        def advance(sim, n_steps):
            t = time.perf_counter()
            try:
                return timer.original(sim, n_steps)
            finally:
                timer.seconds += time.perf_counter() - t
        self.cls.advance = advance
        return self

    def __exit__(self, *exc):
        self.cls.advance = self.original


_ENGINE_LOADED = None


def _engine_loaded() -> str:
    """The hash of the engine sources as this process first imported them (the code it runs)."""
    global _ENGINE_LOADED
    if _ENGINE_LOADED is None:
        from ..engine import _engine_source_hash
        _ENGINE_LOADED = _engine_source_hash()
    return _ENGINE_LOADED


def accuracy_task(payload: dict) -> dict:
    """Run one scenario to its end (timed: the simulation only) and measure its answer."""
    engine = _engine_loaded()
    from ..analysis.analyse import AnalysisError
    from ..analysis.maps import GridError
    from ..model import build_model
    from ..run import RunError, run_scenario
    from ..store import read_run
    threads = payload.get("threads")
    if threads is not None:        # (a task run in the caller's process leaves its threads alone)
        import numba
        numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))
    sc = parse_scenario(payload["scenario"], source=payload.get("source", "<study>"))
    path = Path(payload["run"])
    path.parent.mkdir(parents=True, exist_ok=True)
    # warm-up: load the compiled kernels (one step into a scratch file), outside the timing
    scratch = path.with_name(f"{path.stem}.warmup.{os.getpid()}.h5")
    try:
        run_scenario(sc, scratch, overwrite=True, quiet=True, stop_after_steps=1, reuse_packings=False,
                     model=build_model(sc))
    finally:
        if scratch.exists():
            scratch.unlink()
    model = build_model(sc)
    try:
        with _StepTimer() as stepping:
            c0, t0 = time.process_time(), time.perf_counter()
            res = run_scenario(sc, path, overwrite=True, quiet=True, reuse_packings=False, model=model)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    except RunError as exc:
        # deterministic (the same scenario fails the same way): reported, not retried
        return {"outputs": None, "measure_error": f"the run failed: {exc}", "run_failed": True, "run": str(path),
                "engine": engine}
    measure = payload["measure"]
    out = {"wall_time": wall, "cpu_time": cpu, "stepping_time": stepping.seconds,
           "steps": int(res.steps), "simulated_time": float(res.time),
           "status": res.status, "dt": float(model.time_step.dt), "critical": float(model.time_step.critical),
           "run": str(path), "threads": 1 if threads is None else int(threads), "engine": engine}
    try:
        if measure == "deposit":
            out["outputs"] = M.deposit_outputs(path)
        else:
            with read_run(path) as run:
                out["outputs"] = (M.restitution_outputs(run) if measure == "restitution"
                                  else M.trajectory_outputs(run))
        out["measure_error"] = None
    except (M.MeasureError, AnalysisError, GridError) as exc:
        out["outputs"] = None
        out["measure_error"] = str(exc)
    return out


# --------------------------------------------------------------------------- the dataset
def _var(data, dims, units, long_name, **attrs):
    import xarray as xr
    return xr.Variable(dims, data, attrs={"units": units, "long_name": long_name, **attrs})


def _slope(x, y) -> float:
    """Least-squares slope of log y against log x over the finite positive pairs (NaN with fewer than 2)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    if ok.sum() < 2 or np.ptp(np.log(x[ok])) == 0:
        return math.nan
    return float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0])


class StudyError(Exception):
    """A run of the study that failed (exit status 3) or whose answer could not be measured (2)."""

    def __init__(self, message: str, exit_code: int = 2):
        super().__init__(message)
        self.exit_code = exit_code


def collect(plan: StudyPlan, results: list, *, workers: int | None = 1, command: str = ""):
    """The study's Dataset (every variable with units and long_name)."""
    import xarray as xr

    from .. import __version__
    n = len(plan.runs)
    res, seed_res = results[:n], results[n:]
    for r, spec in zip(results, plan.runs + plan.seed_runs):
        if r.get("measure_error"):
            raise StudyError(f"{plan.option} {spec.value:g}" + (f", seed {spec.seed}" if spec.role == "seed" else "")
                             + f" ({spec.path}): {r['measure_error']}", 3 if r.get("run_failed") else 2)
    units, long = MODES[plan.mode][1], MODES[plan.mode][2]
    dims = ("run",)
    dv = {
        "value": _var(np.array(plan.values, float), dims, units, f"swept value: {long}"),
        "dt": _var(np.array([r["dt"] for r in res]), dims, "s", "time step of the run"),
        "dt_critical": _var(np.array([r["critical"] for r in res]), dims, "s",
                            "critical time step of the run (the smallest of its stages; docs/physics.md)"),
        "wall_time": _var(np.array([r["wall_time"] for r in res]), dims, "s",
                          "wall time of the simulation (run_scenario alone, measured inside the task)"),
        "cpu_time": _var(np.array([r["cpu_time"] for r in res]), dims, "s",
                         "CPU time of the worker process during the simulation"),
        "stepping_time": _var(np.array([r["stepping_time"] for r in res]), dims, "s",
                              "wall time of the time stepping alone (Simulation.advance: no snapshots, "
                              "checkpoints or file writes)"),
        "steps": _var(np.array([r["steps"] for r in res], np.int64), dims, "1", "time steps of the run"),
        "simulated_time": _var(np.array([r["simulated_time"] for r in res]), dims, "s",
                               "simulated time at the end of the run"),
        "is_reference": _var(np.array([1 if i == plan.reference else 0 for i in range(n)], np.int8), dims, "1",
                             "1 for the reference run (its error is 0 by definition)"),
    }
    dv["dt_fraction"] = _var(dv["dt"].values / dv["dt_critical"].values, dims, "1",
                             "dt / dt_critical: the fraction of the critical step the run used")
    if plan.mode == "kn":
        dv["kn"] = _var(np.array(plan.values, float), dims, "N m-1", "kn of the contact laws swept")
    outs = [r["outputs"] for r in res]
    attrs = {}
    err_units = ERROR_UNITS[plan.measure]
    if plan.measure == "restitution":
        ref = plan.analytic if plan.analytic is not None else plan.reference
        e = M.restitution_errors(outs, ref)
        dv["restitution"] = _var(e["restitution"], dims, "1", "energetic restitution of the first impact: "
                                 "(E_after - P_low) / (E_before - P_low) at the contact-free snapshots")
        dv["restitution_reference"] = _var(np.float64(e["reference_value"]), (), "1",
                                           "reference restitution (" + plan.reference_text + ")")
        dv["restitution_error"] = _var(e["absolute_error"], dims, "1", "|e - e_ref|")
        dv["error"] = _var(e["error"], dims, err_units, ERROR_NAMES["restitution"])
        dv["kinetic_before"] = _var(np.array([o["kinetic_before"] for o in outs]), dims, "J",
                                    "kinetic energy at the last contact-free snapshot before the impact")
        dv["kinetic_after"] = _var(np.array([o["kinetic_after"] for o in outs]), dims, "J",
                                   "kinetic energy at the first contact-free snapshot after the impact")
    elif plan.measure == "trajectory":
        e = M.trajectory_errors(outs, plan.reference, plan.window)
        dv["error"] = _var(e["error"], dims, err_units, ERROR_NAMES["trajectory"])
        dv["max_corner_distance"] = _var(e["max_corner_distance"], dims, "m",
                                         "largest distance of a corner to the reference's over the window")
        dv["interpolation_error"] = _var(e["interpolation_error"], dims, "m",
                                         "estimate of the error of taking the run's corners at the reference's "
                                         "instants (cubic Hermite interpolation from the stored velocities; RMS "
                                         "size of its second-order correction; 0 where the instants coincide)")
        dv["window_start"] = _var(np.float64(e["window_start"]), (), "s",
                                  "start of the window: the reference's last contact-free snapshot before its "
                                  "first contact")
        dv["window_end"] = _var(np.float64(e["window_end"]), (), "s", "end of the window")
        attrs["trajectory_instants"] = e["instants"]
        attrs["trajectory_corners"] = e["corners"]
        attrs["trajectory_window_s"] = plan.window
    else:
        seed_outs = [r["outputs"] for r in seed_res] or None
        e = M.deposit_errors(outs, plan.reference, seed_outs)
        dv["error"] = _var(e["error"], dims, err_units, ERROR_NAMES["deposit"])
        for name, m in e["metrics"].items():
            u, ln = m["units"], m["long_name"]
            dv[name] = _var(m["values"], dims, u, ln)
            dv[f"{name}_error"] = _var(m["error"], dims, u, f"{ln}: |value - value of the reference run|")
            if seed_outs:
                dv[f"{name}_seed"] = _var(m["seed_values"], ("seed",), u, f"{ln}: the seed ensemble")
                dv[f"{name}_seed_mean"] = _var(np.float64(m["seed_mean"]), (), u, f"{ln}: mean over the seeds")
                dv[f"{name}_seed_std"] = _var(np.float64(m["seed_std"]), (), u,
                                              f"{ln}: standard deviation over the seeds (the spread of single "
                                              "runs)")
                with np.errstate(invalid="ignore", divide="ignore"):
                    dv[f"{name}_error_in_spreads"] = _var(m["error"] / m["seed_std"], dims, "1",
                                                          f"{ln}: |value - reference| / seed standard deviation")
        if seed_outs:
            dv["seed_relative_spread"] = _var(np.float64(e["seed_relative_spread"]), (), "1",
                                              "RMS over the metrics of the seed standard deviation / |reference "
                                              "value|: the error measure's level for chaotic differences alone")
            dv["seed_wall_time"] = _var(np.array([r["wall_time"] for r in seed_res]), ("seed",), "s",
                                        "wall time of the seed ensemble's runs (simulation only)")
            attrs["seeds_at"] = f"{plan.option} {plan.values[plan.seeds_at]:g}"
    coords = {"run": _var(np.arange(n, dtype=np.int32), dims, "1", "run index (coarse to fine, soft to stiff)")}
    if plan.seeds:
        coords["seed"] = _var(np.array(plan.seeds, np.int64), ("seed",), "1",
                              "simulation.seed of the ensemble's runs (the fill's random orientations)")
    others = [i for i in range(n) if i != plan.reference]
    if plan.study == "dt":
        order = _slope(dv["dt"].values[others], dv["error"].values[others])
        dv["observed_order"] = _var(np.float64(order), (), "1",
                                    "least-squares slope of log(error) against log(dt) over the runs but the "
                                    "reference")
    cpu = os.cpu_count() or 1
    attrs.update({
        "title": f"dembox study {plan.study}: {plan.title}", "source": plan.scenario_path,
        "study": plan.study, "swept": f"{plan.option}: {long}", "measure": plan.measure,
        "measure_chosen": "automatically (docs/accuracy.md)" if plan.measure_auto else "--measure",
        "reference": plan.reference_text, "workers": "" if workers is None else int(workers),
        "threads_per_run": plan.threads, "cpu_count": cpu, "timing_note": TIMING_NOTE,
        "run_files": "\n".join(r["run"] for r in results), "Conventions": "CF-1.8",
        "engine_source_hash": " ".join(sorted({str(r.get("engine", "?")) for r in results})),
        "history": command or "dembox study", "dembox_version": __version__,
        "references": "docs/accuracy.md (dembox study); docs/physics.md (time step); docs/analysis.md (metrics)",
    })
    if plan.pair:
        attrs["pair"] = ",".join(plan.pair)
    return xr.Dataset(data_vars=dv, coords=coords, attrs=attrs)


def table(ds) -> str:
    """A readable summary of the study's Dataset."""
    measure = ds.attrs["measure"]
    lines = [f"{ds.attrs['title']}", f"  measure: {measure} ({ds.attrs['measure_chosen']}); reference: "
                                     f"{ds.attrs['reference']}"]
    eu = ds["error"].attrs["units"]
    head = f"  {'value':>11} {'dt (s)':>10} {'dt/crit':>8} {'steps':>9} {'wall (s)':>9} {'step (s)':>9} " \
           f"{'error (' + eu + ')':>12}"
    extra = []
    if measure == "restitution":
        extra = [("restitution", "{:>12.6f}")]
        head += f" {'restitution':>12}"
    elif measure == "trajectory":
        extra = [("max_corner_distance", "{:>12.3e}"), ("interpolation_error", "{:>12.1e}")]
        head += f" {'max (m)':>12} {'interp (m)':>12}"
    else:
        extra = [(m, "{:>9.4g}") for m in M.DEPOSIT_METRICS]
        head += "".join(f" {m:>9}" for m in M.DEPOSIT_METRICS)
    lines.append(head)
    for i in range(ds.sizes["run"]):
        ref = " *" if int(ds["is_reference"].values[i]) else ""
        row = (f"  {float(ds['value'].values[i]):>11.4g} {float(ds['dt'].values[i]):>10.3e} "
               f"{float(ds['dt_fraction'].values[i]):>8.4f} {int(ds['steps'].values[i]):>9d} "
               f"{float(ds['wall_time'].values[i]):>9.2f} {float(ds['stepping_time'].values[i]):>9.2f} "
               f"{float(ds['error'].values[i]):>12.3e}")
        for name, fmt in extra:
            row += " " + fmt.format(float(ds[name].values[i]))
        lines.append(row + ref)
    if int(ds["is_reference"].values.sum()):
        lines.append("  (* the reference run)")
    if "observed_order" in ds and math.isfinite(float(ds["observed_order"])):
        lines.append(f"  observed order: error ~ dt^{float(ds['observed_order']):.2f}")
    if "seed" in ds.coords:
        lines.append(f"  seed ensemble ({ds.attrs.get('seeds_at', '')}, seeds "
                     + ", ".join(str(int(s)) for s in ds["seed"].values) + "): mean +- standard deviation")
        for m in M.DEPOSIT_METRICS:
            lines.append(f"    {m:<8} {float(ds[f'{m}_seed_mean']):.4g} +- {float(ds[f'{m}_seed_std']):.2g} "
                         f"{ds[m].attrs['units']}; largest error of the study runs "
                         f"{float(np.nanmax(ds[f'{m}_error'].values)):.2g}")
        lines.append(f"    relative spread (RMS over the metrics): {float(ds['seed_relative_spread']):.3e}")
    return "\n".join(lines)
