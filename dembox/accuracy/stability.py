"""Stability map of the time step: contact stiffness kn against dt / dt_crit (issue 6).

Two cases, both run through the ordinary run loop (`dembox.run.run_scenario`:
the refusal of a dt above the critical step, the non-finite check every step,
the energy guard `Simulation.check_energy` at every snapshot):

* ``drop``: the paper's brick (31 x 15 x 8 mm, radius 1 mm, 1700 kg/m3) hitting a
  forex plate, Table 1 brick/support law (en2 0.53, kt_kn 0.42, mu 0.46) with kn
  varied.  The brick of scenarios/brick_drop.toml (orientation [20, 0, 30] deg,
  0.3 m/s along x, 5 rad/s about z) starts with its lowest point 0.5 mm above
  the plate, falling at the speed of an 8 cm drop, so that even the smallest
  steps reach the impact; 1 s (impact and bounces, about 0.3 s, then at rest).
* ``pile``: 200 bricks at rest in an open box of forex (inner 132 x 132 mm, 160 mm
  deep), brick/brick law of Table 1 (en2 0.13, kt_kn 0.27, mu 0.86) and the
  brick/support law for the walls, both with the same kn; 5 s at rest.  The pile
  is poured and settled once (:func:`build_pile`), then every cell starts from
  that state at rest (positions and orientations, zero velocities, new contacts).

Each cell is classified (:data:`OUTCOMES`):

* ``refused``: the run was refused before any step (dt above dt_crit without
  ``allow_unstable_dt``);
* ``guard-stopped``: the run was stopped with a message (non-finite state, energy
  growth, a body moving more than half the skin in a step); exit status 3 in the CLI;
* ``stable``: the run finished and stayed sane: finite, its mechanical energy
  (kinetic + potential + elastic) never rose above its lowest earlier value by
  more than ``RISE_TOLERANCE`` of the reference energy, no body escaped;
* ``unstable-silent``: the run finished ("complete") but broke one of these: the
  failure the guard exists to prevent.

Runs are capped: min(full duration, ``max_steps`` steps) -- see docs/stability.md.
"""
from __future__ import annotations

import io
import math
import re
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

BRICK_SIZE = (0.031, 0.015, 0.008)      # m, outer size (rounding included)
BRICK_RADIUS = 0.001                    # m
BRICK_DENSITY = 1700.0                  # kg/m3
FOREX_DENSITY = 1400.0                  # kg/m3
SUPPORT_LAW = {"en2": 0.53, "kt_kn": 0.42, "mu": 0.46}   # Table 1, brick/support
BRICK_LAW = {"en2": 0.13, "kt_kn": 0.27, "mu": 0.86}     # Table 1, brick/brick
GRAVITY = (0.0, -9.81, 0.0)             # m/s2, y up

DEFAULT_KN = (1.0e4, 1.0e5, 1.0e6, 1.0e7, 1.0e8, 1.0e9)                 # N/m
#: dt / dt_crit: the brief's range 0.01 to 2, and 3, 4, 5 beyond it, where the runs do go unstable
DEFAULT_RATIOS = (0.01, 0.03, 0.1, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 3.0, 4.0, 5.0)

OUTCOMES = ("refused", "guard-stopped", "stable", "unstable-silent")
NOT_RUN, REFUSED, GUARD, STABLE, SILENT = -1, 0, 1, 2, 3

#: a run is unstable when its mechanical energy (kinetic + potential + elastic), which
#: dissipative contacts under gravity can only lower, rose above its lowest value so far by
#: more than this fraction of the reference energy (initial kinetic + elastic energy + the
#: weight of every body lifted by REFERENCE_LIFT); sampled at the snapshots
RISE_TOLERANCE = 0.05
REFERENCE_LIFT = 1.0e-3                 # m

# drop: where the brick starts
DROP_ORIENTATION_DEG = (20.0, 0.0, 30.0)
DROP_GAP = 5.0e-4                       # m, lowest point of the brick above the plate
DROP_HEIGHT = 0.08                      # m, the fall its vertical speed corresponds to
DROP_VELOCITY_X = 0.3                   # m/s
DROP_SPIN_Z = 5.0                       # rad/s

# pile: the box (inner size along world x, z and the depth along y) and the pour
PILE_COUNT = 200
PILE_BOX = (0.132, 0.132, 0.16)         # m, inner size: x, z, depth (y)
PILE_WALL = 0.006                       # m
PILE_WALL_RADIUS = 0.002                # m
PILE_SPACING = 0.022                    # m, lattice pitch of the pour
PILE_POUR_KN = 1.0e5                    # N/m, kn of the pour
PILE_SETTLE_KN = 1.0e7                  # N/m, kn of the final settling (see build_pile)
PILE_SKIN = 0.002                       # m


@dataclass(frozen=True)
class Case:
    name: str
    duration: float          # s, the full run
    snapshot_every: float    # s, as a user would write it (lowered for short, capped runs)
    max_steps: int           # default cap on the steps of one cell
    escape: float            # m, a body displaced farther than this has escaped
    description: str


CASES = {
    "drop": Case("drop", 1.0, 1.0e-3, 8_000_000, DROP_HEIGHT,
                 "brick hitting a forex plate (Table 1 brick/support law), 1 s"),
    "pile": Case("pile", 5.0, 1.0e-2, 100_000, 0.5 * BRICK_SIZE[0],
                 "200 bricks at rest in a forex box (Table 1 brick/brick law), 5 s"),
}
MIN_SNAPSHOTS = 20       # a capped run still records (and checks) at least this many snapshots


@dataclass
class Pile:
    """A settled pile: free-body poses at rest (world frame)."""
    pos: np.ndarray          # (n, 3) m
    quat: np.ndarray         # (n, 4) unit quaternions [w, x, y, z]
    kn_settle: float         # N/m, kn of the last settling
    info: dict               # how it was made (stages, times, kinetic energy)


# ----------------------------------------------------------------------------- scenarios
def _doc(title: str, dt, duration: float, snapshot_every: float, allow_unstable_dt: bool = False) -> dict:
    sim = {"dt": "auto" if dt is None else float(dt), "duration": float(duration),
           "gravity": list(GRAVITY), "seed": 1}
    if allow_unstable_dt:
        sim["allow_unstable_dt"] = True
    return {
        "format": 1, "title": title, "simulation": sim,
        "output": {"file": "stability_cell.h5", "snapshot_every": float(snapshot_every),
                   "checkpoint_every": float(max(duration, snapshot_every))},
        "materials": {"brick": {"density": BRICK_DENSITY}, "forex": {"density": FOREX_DENSITY}},
        "interactions": [],
        "shapes": {"brick": {"type": "box", "size": list(BRICK_SIZE), "radius": BRICK_RADIUS}},
        "bodies": [], "supports": [],
    }


def drop_start() -> tuple[list, list]:
    """(position, velocity) of the drop's brick: lowest point DROP_GAP above the plate."""
    from ..shapes import quat_from_euler_deg, quat_to_matrix
    R = quat_to_matrix(quat_from_euler_deg(*DROP_ORIENTATION_DEG))
    h = 0.5 * np.asarray(BRICK_SIZE) - BRICK_RADIUS
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
    lowest = float(np.min(corners @ R.T, axis=0)[1]) - BRICK_RADIUS   # below the centre
    plate_top = 0.001                                                 # the plate core at y = 0, r = 1 mm
    y = plate_top + DROP_GAP - lowest
    vy = -math.sqrt(2.0 * abs(GRAVITY[1]) * DROP_HEIGHT)
    return [0.0, y, 0.0], [DROP_VELOCITY_X, vy, 0.0]


def drop_doc(kn: float, dt, duration: float, snapshot_every: float, allow_unstable_dt: bool = False) -> dict:
    doc = _doc(f"stability map: brick drop, kn = {kn:g} N/m", dt, duration, snapshot_every, allow_unstable_dt)
    doc["interactions"].append({"pair": ["brick", "forex"], "kn": float(kn), **SUPPORT_LAW})
    pos, vel = drop_start()
    doc["bodies"].append({"name": "brick", "shape": "brick", "material": "brick", "position": pos,
                          "orientation_deg": list(DROP_ORIENTATION_DEG), "velocity": vel,
                          "angular_velocity": [0.0, 0.0, DROP_SPIN_Z]})
    doc["supports"].append({"name": "floor", "type": "rectangle", "material": "forex",
                            "origin": [-1.0, 0.0, -1.0], "u": [2.0, 0.0, 0.0], "v": [0.0, 0.0, 2.0],
                            "radius": 0.001})
    return doc


def _pile_frame(doc: dict, kn: float) -> dict:
    doc["interactions"].append({"pair": ["brick", "forex"], "kn": float(kn), **SUPPORT_LAW})
    doc["interactions"].append({"pair": ["brick", "brick"], "kn": float(kn), **BRICK_LAW})
    lx, lz, depth = PILE_BOX
    # box frame: x along world x, y across along world -z, z (depth, base -> lid) along world y
    doc["supports"].append({"name": "box", "type": "box", "material": "forex", "size": [lx, lz, depth],
                            "walls": ["base", "gate", "back", "left", "right"], "wall_thickness": PILE_WALL,
                            "radius": PILE_WALL_RADIUS, "position": [0.0, 0.5 * depth, 0.0],
                            "orientation_deg": [-90.0, 0.0, 0.0]})
    doc["simulation"]["skin"] = PILE_SKIN
    return doc


def pile_doc(kn: float, dt, duration: float, snapshot_every: float, pile: Pile,
             allow_unstable_dt: bool = False) -> dict:
    doc = _doc(f"stability map: {len(pile.pos)} bricks at rest, kn = {kn:g} N/m", dt, duration,
               snapshot_every, allow_unstable_dt)
    _pile_frame(doc, kn)
    doc["bodies"] = [{"name": f"brick{k}", "shape": "brick", "material": "brick",
                      "position": [float(x) for x in pile.pos[k]],
                      "orientation": [float(x) for x in pile.quat[k]]} for k in range(len(pile.pos))]
    return doc


def _parse(doc: dict, source: str):
    import tomli_w

    from ..scenario import parse_scenario
    return parse_scenario(tomli_w.dumps(doc), source=source)


# ----------------------------------------------------------------------------- the pile
def _final_poses(path: Path, nfree: int) -> tuple[np.ndarray, np.ndarray, dict]:
    from ..store import read_run
    with read_run(path) as run:
        ck = run.load_checkpoint()
        stages = run.attrs.get("stages", "")
    return np.array(ck["pos"][:nfree], float), np.array(ck["quat"][:nfree], float), {"stages": stages}


def _settle(doc: dict, path: Path, max_duration: float, rest_ke: float, rest_time: float) -> None:
    from ..run import run_scenario
    doc["simulation"].pop("duration", None)
    doc["stages"] = [{"name": "settle", "until": "rest", "max_duration": float(max_duration),
                      "rest_kinetic_energy": float(rest_ke), "rest_time": float(rest_time)}]
    sc = _parse(doc, f"<stability pile settle {path.name}>")
    run_scenario(sc, path, overwrite=True, quiet=True, reuse_packings=False, stream=io.StringIO())


def build_pile(workdir, *, count: int = PILE_COUNT, kn_settle: float = PILE_SETTLE_KN, seed: int = 1,
               rebuild: bool = False, log=None) -> Pile:
    """Pour `count` bricks into the box and let them settle; cached in `workdir`.

    Two runs (through run_scenario, kept in workdir): the pour, a random fill on a
    loose lattice dropped into the box at kn = PILE_POUR_KN until rest (the
    default rest criterion, at most 2 s); then the settled poses, velocities set to
    zero and contacts new, settled again at `kn_settle` until the kinetic energy
    stays below 1e-8 J per brick for 0.05 s (at most 0.5 s).  The second settling
    leaves overlaps of the order of the weight / kn_settle: at a stiffer kn the
    cells start slightly too compressed, at a softer one slightly too loose, and
    sag or spring back at the start (the transient, docs/stability.md)."""
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    cache = workdir / f"pile_{count}_seed{seed}_kn{kn_settle:.0e}.npz"
    if cache.exists() and not rebuild:
        z = np.load(cache, allow_pickle=False)
        import json
        return Pile(pos=z["pos"], quat=z["quat"], kn_settle=float(z["kn_settle"]), info=json.loads(str(z["info"])))
    say = log or (lambda s: None)
    c0 = time.process_time()
    lx, lz, depth = PILE_BOX
    doc = _pile_frame(_doc("stability map: pile pour", None, 1.0, 0.01), PILE_POUR_KN)
    doc["simulation"]["seed"] = int(seed)
    doc["fills"] = [{"name": "pile", "type": "random", "container": "box", "shape": "brick",
                     "material": "brick", "count": int(count), "bottom": "base", "spacing": PILE_SPACING}]
    pour = workdir / f"pile_{count}_seed{seed}_pour.h5"
    say(f"pile: pouring {count} bricks at kn = {PILE_POUR_KN:g} N/m -> {pour}")
    _settle(doc, pour, max_duration=2.0, rest_ke=1.0e-6 * count, rest_time=0.05)
    pos, quat, info_pour = _final_poses(pour, count)
    pile = Pile(pos=pos, quat=quat, kn_settle=PILE_POUR_KN, info={})
    settled = workdir / f"pile_{count}_seed{seed}_kn{kn_settle:.0e}.h5"
    say(f"pile: settling again at kn = {kn_settle:g} N/m -> {settled}")
    doc = pile_doc(kn_settle, None, 1.0, 0.01, pile)
    _settle(doc, settled, max_duration=0.5, rest_ke=1.0e-8 * count, rest_time=0.05)
    pos, quat, info_settle = _final_poses(settled, count)
    info = {"pour": info_pour["stages"], "settle": info_settle["stages"], "pour_kn": PILE_POUR_KN,
            "kn_settle": kn_settle, "cpu_s": time.process_time() - c0,
            "top": float(np.max(pos[:, 1])), "bottom": float(np.min(pos[:, 1]))}
    import json
    np.savez(cache, pos=pos, quat=quat, kn_settle=kn_settle, info=json.dumps(info))
    say(f"pile: done in {info['cpu_s']:.0f} s CPU; centres from y = {info['bottom']:.4f} to {info['top']:.4f} m")
    return Pile(pos=pos, quat=quat, kn_settle=kn_settle, info=info)


# ----------------------------------------------------------------------------- one cell
def case_doc(case: str, kn: float, dt, duration: float, snapshot_every: float, pile: Pile | None = None,
             allow_unstable_dt: bool = False) -> dict:
    if case == "drop":
        return drop_doc(kn, dt, duration, snapshot_every, allow_unstable_dt)
    if case == "pile":
        if pile is None:
            raise ValueError("the pile case needs a settled pile (build_pile)")
        return pile_doc(kn, dt, duration, snapshot_every, pile, allow_unstable_dt)
    raise ValueError(f"unknown case {case!r} (expected one of {', '.join(CASES)})")


def critical_step(case: str, kn: float, pile: Pile | None = None) -> float:
    """dt_crit (s) of the case at this kn, as the model computes it (dembox.model.critical_time_step)."""
    from ..model import build_model
    spec = CASES[case]
    sc = _parse(case_doc(case, kn, None, spec.duration, spec.snapshot_every, pile), f"<{case} dt_crit>")
    return float(build_model(sc).time_step.critical)


_T_RE = re.compile(r"t = ([0-9.eE+-]+) s")


def _stop_kind(message: str) -> str:
    if "deeper than" in message or "could not be followed" in message:
        return "deep"
    if "non-finite" in message:
        return "non-finite"
    if "mechanical energy grew" in message:
        return "energy"
    if "Verlet skin" in message:
        return "skin"
    return "other"


def classify(*, finite: bool, rise_relative: float, escaped: bool) -> int:
    """The class of a run that finished: STABLE when sane, SILENT otherwise."""
    if not finite or not math.isfinite(rise_relative):
        return SILENT
    if rise_relative > RISE_TOLERANCE or escaped:
        return SILENT
    return STABLE


def _metrics(path: Path, case: Case) -> dict:
    """Diagnostics of a finished run from its file (every snapshot row)."""
    from ..store import read_run
    with read_run(path) as run:
        e = run.series("energy")
        pos = run.series("snapshots", names=["position"])["position"]
        mass = np.asarray(run.model["bodies"]["mass"], float)
    kinetic = e["kinetic_translational"] + e["kinetic_rotational"]
    elastic = sum(e[k] for k in e if k.startswith("elastic_"))
    mech = kinetic + e["potential"] + elastic
    finite = bool(np.all(np.isfinite(mech)) and np.all(np.isfinite(pos)))
    e_ref = float(kinetic[0] + elastic[0] + np.sum(mass) * abs(GRAVITY[1]) * REFERENCE_LIFT)
    growth = float(np.max(mech - mech[0])) if finite else math.inf
    rise = float(np.max(mech - np.minimum.accumulate(mech))) if finite else math.inf
    disp = np.linalg.norm(pos - pos[0], axis=-1) if finite else np.full(pos.shape[:-1], math.inf)
    lift = float(np.max(pos[..., 1] - pos[0][None, :, 1])) if finite else math.inf
    if case.name == "drop":
        # the brick can rebound at most as high as it fell; it must stay on the plate
        escaped = bool(lift > case.escape or np.max(np.abs(pos[..., [0, 2]])) > 1.0)
    else:
        escaped = bool(np.max(disp) > case.escape)
    return {"finite": finite, "energy_growth": growth, "energy_reference": e_ref,
            "energy_growth_relative": growth / e_ref, "energy_rise": rise, "energy_rise_relative": rise / e_ref,
            "max_displacement": float(np.max(disp)), "max_rise": lift, "escaped": escaped, "final_kinetic_energy": float(kinetic[-1]),
            "initial_mechanical_energy": float(mech[0]), "rows": int(mech.shape[0])}


def run_cell(case: str, kn: float, ratio: float | None, *, allow_unstable_dt: bool = False,
             pile: Pile | None = None, max_steps: int | None = None, dt_crit: float | None = None,
             workdir=None) -> dict:
    """Run one cell of the map: dt = ratio * dt_crit (ratio None: dt = "auto").

    The run lasts min(the case's duration, max_steps steps) and goes through
    run_scenario exactly as `dembox run` would.  Returns a dict: outcome (one of
    REFUSED, GUARD, STABLE, SILENT), message, stop_kind, dt, dt_crit, steps,
    simulated_time, capped, cpu_time and the diagnostics of _metrics (NaN when
    the run did not finish)."""
    from ..model import TimeStepError, build_model
    from ..run import RunError, run_scenario
    spec = CASES[case]
    max_steps = spec.max_steps if max_steps is None else int(max_steps)
    crit = critical_step(case, kn, pile) if dt_crit is None else float(dt_crit)
    dt_guess = 0.25 * crit if ratio is None else float(ratio) * crit
    full = max(1, int(math.ceil(spec.duration / dt_guess - 1e-9)))
    n = min(full, max_steps)
    duration = spec.duration if n == full else n * dt_guess
    snapshot = min(spec.snapshot_every, duration / MIN_SNAPSHOTS)
    if ratio is not None:
        snapshot = max(snapshot, dt_guess)
    doc = case_doc(case, kn, None if ratio is None else dt_guess, duration, snapshot, pile, allow_unstable_dt)
    label = "auto" if ratio is None else f"{ratio:g}"
    sc = _parse(doc, f"<stability {case} kn={kn:g} dt/dt_crit={label}>")
    nan = math.nan
    out = {"case": case, "kn": float(kn), "ratio": nan if ratio is None else float(ratio), "auto": ratio is None,
           "allow_unstable_dt": bool(allow_unstable_dt), "dt_crit": crit, "dt": nan, "outcome": NOT_RUN,
           "message": "", "stop_kind": "", "steps": 0, "planned_steps": n, "simulated_time": 0.0,
           "capped": n < full, "full_duration": spec.duration, "cpu_time": 0.0,
           "finite": False, "energy_growth": nan, "energy_reference": nan, "energy_growth_relative": nan,
           "energy_rise": nan, "energy_rise_relative": nan, "max_displacement": nan, "max_rise": nan, "escaped": False, "final_kinetic_energy": nan,
           "initial_mechanical_energy": nan, "rows": 0}
    c0 = time.process_time()
    try:
        model = build_model(sc, allow_unstable_dt=allow_unstable_dt)
    except TimeStepError as exc:
        out.update(outcome=REFUSED, message=str(exc), stop_kind="refused", dt=dt_guess)
        return out
    out["dt"] = float(model.time_step.dt)
    own = workdir is None
    tmp = tempfile.TemporaryDirectory(prefix="dembox_stability_") if own else None
    where = Path(tmp.name if own else workdir)
    where.mkdir(parents=True, exist_ok=True)
    path = where / f"cell_{case}.h5"
    try:
        try:
            result = run_scenario(sc, path, overwrite=True, quiet=True, allow_unstable_dt=allow_unstable_dt,
                                  model=model, reuse_packings=False, stream=io.StringIO())
        except RunError as exc:
            msg = str(exc)
            out["cpu_time"] = time.process_time() - c0
            if exc.exit_code == 3:
                m = _T_RE.search(msg)
                t = float(m.group(1)) if m else nan
                out.update(outcome=GUARD, message=msg, stop_kind=_stop_kind(msg), simulated_time=t,
                           steps=int(round(t / out["dt"])) if math.isfinite(t) else 0)
            else:
                out.update(outcome=REFUSED, message=msg, stop_kind="refused")
            return out
        out["cpu_time"] = time.process_time() - c0
        out.update(steps=int(result.steps), simulated_time=float(result.time))
        out.update(_metrics(path, spec))
        out["outcome"] = classify(finite=out["finite"], rise_relative=out["energy_rise_relative"],
                                  escaped=out["escaped"])
        if out["outcome"] == SILENT:
            out["message"] = (f"finished without a stop although unstable: the mechanical energy rose "
                              f"{out['energy_rise']:.3g} J above its lowest value "
                              f"({out['energy_rise_relative']:.3g} of the reference energy), max displacement "
                              f"{out['max_displacement']:.3g} m, finite {out['finite']}")
        return out
    finally:
        if path.exists():
            path.unlink()
        if tmp is not None:
            tmp.cleanup()


# ----------------------------------------------------------------------------- the map
#: per-run diagnostics stored in the Dataset: name -> (units, long name)
RUN_VARS = {
    "dt": ("s", "time step of the run"),
    "steps": ("1", "steps computed (up to the stop for a guard-stopped run)"),
    "planned_steps": ("1", "steps the run would have made: min(full duration / dt, max_steps)"),
    "simulated_time": ("s", "simulated time reached"),
    "capped": ("1", "1 when the run was cut to max_steps before the case's full duration"),
    "cpu_time": ("s", "CPU time of the run (process time)"),
    "energy_growth": ("J", "largest rise of the mechanical energy (kinetic + potential + elastic) above its "
                           "initial value, over the snapshots"),
    "energy_reference": ("J", "reference energy: initial kinetic + elastic energy + the weight of every body "
                              "lifted by 1 mm"),
    "energy_growth_relative": ("1", "energy_growth / energy_reference"),
    "energy_rise": ("J", "largest rise of the mechanical energy above its lowest earlier value, over the "
                         "snapshots (it can only fall in the physics)"),
    "energy_rise_relative": ("1", "energy_rise / energy_reference (the run is unstable above rise_tolerance)"),
    "max_displacement": ("m", "largest displacement of a body's centre from its start, over the snapshots"),
    "max_rise": ("m", "largest rise of a body's centre above its start, over the snapshots"),
    "final_kinetic_energy": ("J", "kinetic energy at the last snapshot"),
}
_STR_VARS = {"message": "message of the refusal or of the guard, or why the run is called unstable",
             "stop_kind": "refused, non-finite, energy, skin, or empty"}


def _outcome_attrs(long_name: str) -> dict:
    return {"units": "1", "long_name": long_name, "flag_values": np.array([NOT_RUN, REFUSED, GUARD, STABLE, SILENT],
                                                                          np.int8),
            "flag_meanings": "not_run refused guard_stopped stable unstable_silent"}


def stability_map(case: str, kns=DEFAULT_KN, ratios=DEFAULT_RATIOS, *, pile: Pile | None = None,
                  max_steps: int | None = None, workdir=None, log=None):
    """The map of one case as an xarray Dataset (dims kn, ratio; the dt = "auto" runs along kn).

    For each kn: one run with dt = "auto"; for each ratio one run without
    allow_unstable_dt (`outcome`: refused when dt > dt_crit) and, where that was
    refused, the same run with it (`outcome_forced`; equal to `outcome` where dt
    <= dt_crit).  The per-run diagnostics are those of the run actually made
    (the forced one where the default was refused)."""
    import xarray as xr
    say = log or (lambda s: None)
    kns = [float(k) for k in kns]
    ratios = [float(r) for r in ratios]
    spec = CASES[case]
    cap = spec.max_steps if max_steps is None else int(max_steps)
    nk, nr = len(kns), len(ratios)
    outcome = np.full((nk, nr), NOT_RUN, np.int8)
    forced = np.full((nk, nr), NOT_RUN, np.int8)
    grid = {name: np.full((nk, nr), np.nan) for name in RUN_VARS}
    strings = {name: np.full((nk, nr), "", dtype=object) for name in _STR_VARS}
    refusal = np.full((nk, nr), "", dtype=object)
    auto_outcome = np.full(nk, NOT_RUN, np.int8)
    auto = {name: np.full(nk, np.nan) for name in RUN_VARS}
    auto_str = {name: np.full(nk, "", dtype=object) for name in _STR_VARS}
    crit = np.zeros(nk)
    cells = []
    for a, kn in enumerate(kns):
        crit[a] = critical_step(case, kn, pile)
        r = run_cell(case, kn, None, pile=pile, max_steps=cap, dt_crit=crit[a], workdir=workdir)
        cells.append(r)
        auto_outcome[a] = r["outcome"]
        for name in RUN_VARS:
            auto[name][a] = float(r[name])
        for name in _STR_VARS:
            auto_str[name][a] = r[name]
        say(_cell_line(r))
        for b, ratio in enumerate(ratios):
            r = run_cell(case, kn, ratio, pile=pile, max_steps=cap, dt_crit=crit[a], workdir=workdir)
            outcome[a, b] = r["outcome"]
            if r["outcome"] == REFUSED:
                refusal[a, b] = r["message"]
                say(_cell_line(r))
                r = run_cell(case, kn, ratio, allow_unstable_dt=True, pile=pile, max_steps=cap,
                             dt_crit=crit[a], workdir=workdir)
            cells.append(r)
            forced[a, b] = r["outcome"]
            for name in RUN_VARS:
                grid[name][a, b] = float(r[name])
            for name in _STR_VARS:
                strings[name][a, b] = r[name]
            say(_cell_line(r))
    dv = {
        "dt_crit": (("kn",), crit, {"units": "s", "long_name": "critical time step (dembox.model.critical_time_step)"}),
        "outcome": (("kn", "ratio"), outcome, _outcome_attrs("outcome without allow_unstable_dt")),
        "outcome_forced": (("kn", "ratio"), forced,
                           _outcome_attrs("outcome with allow_unstable_dt where the default run was refused")),
        "refusal": (("kn", "ratio"), refusal.astype(str), {"units": "1", "long_name": "message of the refusal"}),
        "auto_outcome": (("kn",), auto_outcome, _outcome_attrs("outcome with dt = \"auto\"")),
        "auto_ratio": (("kn",), auto["dt"] / crit, {"units": "1", "long_name": "dt / dt_crit of dt = \"auto\""}),
    }
    for name, (units, long_name) in RUN_VARS.items():
        dv[name] = (("kn", "ratio"), grid[name], {"units": units, "long_name": long_name + " (the run made)"})
        dv["auto_" + name] = (("kn",), auto[name], {"units": units, "long_name": long_name + ", dt = \"auto\""})
    for name, long_name in _STR_VARS.items():
        dv[name] = (("kn", "ratio"), strings[name].astype(str), {"units": "1", "long_name": long_name})
        dv["auto_" + name] = (("kn",), auto_str[name].astype(str), {"units": "1", "long_name": long_name})
    ds = xr.Dataset(
        {k: xr.Variable(d, v, attrs=at) for k, (d, v, at) in dv.items()},
        coords={"kn": xr.Variable(("kn",), np.array(kns), {"units": "N/m", "long_name": "normal stiffness"}),
                "ratio": xr.Variable(("ratio",), np.array(ratios),
                                     {"units": "1", "long_name": "dt / dt_crit"})})
    from .. import __version__
    ds.attrs.update({
        "title": f"dembox stability map: {spec.description}",
        "case": case, "max_steps": cap, "full_duration_s": spec.duration,
        "rise_tolerance": RISE_TOLERANCE, "reference_lift_m": REFERENCE_LIFT,
        "escape_distance_m": spec.escape, "outcomes": " ".join(OUTCOMES),
        "dembox_version": __version__,
        "total_cpu_time_s": float(sum(c["cpu_time"] for c in cells)),
    })
    if pile is not None:
        import json
        ds.attrs["pile_kn_settle"] = float(pile.kn_settle)
        ds.attrs["pile_count"] = int(len(pile.pos))
        ds.attrs["pile_info"] = json.dumps(pile.info)
    return ds


def counts(ds) -> dict:
    """How many cells of each class: default (auto runs included) and forced."""
    out = {}
    for label, arrs in (("default", (ds["outcome"].values.ravel(), ds["auto_outcome"].values)),
                        ("forced", (ds["outcome_forced"].values.ravel(), ds["auto_outcome"].values))):
        allv = np.concatenate(arrs)
        out[label] = {name: int(np.sum(allv == code)) for code, name in enumerate(OUTCOMES)}
    return out


def write_netcdf(ds, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    ds.to_netcdf(tmp)
    tmp.replace(path)
    return path


_SHORT = {REFUSED: "refused", GUARD: "guard", STABLE: "stable", SILENT: "SILENT", NOT_RUN: "-"}


def _cell_text(outcome: int, stop_kind: str, steps: float, t: float, capped: float, full: float,
               rise: float = math.nan) -> str:
    if outcome == GUARD:
        kind = {"non-finite": "NaN", "energy": "energy", "skin": "skin", "deep": "deep"}.get(stop_kind, stop_kind)
        return f"{kind}\n@{int(steps)}"
    if outcome in (STABLE, SILENT):
        span = _steps_text(steps) if capped else f"{full:g} s"
        rise_text = "" if not math.isfinite(rise) else ("\nrise 0" if rise <= 0 else f"\nrise {rise:.0e}")
        return f"{_SHORT[outcome]}\n{span}{rise_text}"
    return _SHORT.get(outcome, "?")


def _steps_text(steps: float) -> str:
    s = int(steps)
    return f"{s / 1e6:.3g}M" if s >= 1_000_000 else (f"{s / 1e3:.3g}k" if s >= 1000 else str(s))


def _cell_line(r: dict) -> str:
    label = "auto" if r["auto"] else f"{r['ratio']:g}"
    flag = " --allow-unstable-dt" if r["allow_unstable_dt"] else ""
    status = _SHORT[r["outcome"]]
    extra = ""
    if r["outcome"] == GUARD:
        extra = f" ({r['stop_kind']} at step {r['steps']})"
    elif r["outcome"] in (STABLE, SILENT):
        extra = (f" ({r['steps']} steps, t = {r['simulated_time']:.4g} s{' capped' if r['capped'] else ''}, "
                 f"rise {r['energy_rise_relative']:.2e}, growth {r['energy_growth_relative']:.2e}, max disp {r['max_displacement']:.2e} m)")
    return (f"{r['case']} kn={r['kn']:.0e} dt/dt_crit={label}{flag}: {status}{extra} "
            f"[{r['cpu_time']:.1f} s CPU]")


def format_table(ds) -> str:
    """The map as text: one line per kn, one column per dt / dt_crit (auto first)."""
    ratios = [float(r) for r in ds["ratio"].values]
    head = f"{'kn (N/m)':>9} {'dt_crit (s)':>11} | {'auto':>8} | " + " ".join(f"{r:>9g}" for r in ratios)
    lines = [f"{ds.attrs.get('title', '')}  (cap {ds.attrs.get('max_steps')} steps)", head, "-" * len(head)]
    for a, kn in enumerate(ds["kn"].values):
        row = f"{kn:>9.0e} {float(ds['dt_crit'][a]):>11.3e} | {_word(ds, a, None):>8} | "
        row += " ".join(f"{_word(ds, a, b):>9}" for b in range(len(ratios)))
        lines.append(row)
    c = counts(ds)
    lines.append("legend: stable, guard (stopped: E energy, N non-finite, S skin), refused (-> forced outcome "
                 "with --allow-unstable-dt after '/'), SILENT = unstable but not stopped")
    lines.append("default (without the flag): " + ", ".join(f"{k} {v}" for k, v in c["default"].items()))
    lines.append("forced (with the flag where refused): " + ", ".join(f"{k} {v}" for k, v in c["forced"].items()))
    return "\n".join(lines)


def _word(ds, a, b) -> str:
    def one(code, kind):
        if code == GUARD:
            return "guard:" + {"non-finite": "N", "energy": "E", "skin": "S"}.get(kind, "?")
        return _SHORT[int(code)]
    if b is None:
        return one(int(ds["auto_outcome"][a]), str(ds["auto_stop_kind"][a].values))
    d = int(ds["outcome"][a, b])
    f = int(ds["outcome_forced"][a, b])
    kind = str(ds["stop_kind"][a, b].values)
    if d == REFUSED and f != REFUSED:
        return "R/" + one(f, kind)
    return one(d, kind)


def plot_map(ds, path) -> Path:
    """A PNG of the map: rows kn, columns dt = "auto" then dt / dt_crit; colour = outcome of the
    run made (forced where the default was refused, those cells hatched)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch, Rectangle
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    kns = ds["kn"].values
    ratios = ds["ratio"].values
    colours = {REFUSED: "#bdbdbd", GUARD: "#fdae61", STABLE: "#a6d96a", SILENT: "#d7191c", NOT_RUN: "#ffffff"}
    codes = [NOT_RUN, REFUSED, GUARD, STABLE, SILENT]
    cmap = ListedColormap([colours[c] for c in codes])
    nk, nr = len(kns), len(ratios)
    img = np.zeros((nk, nr + 1))
    img[:, 0] = ds["auto_outcome"].values
    img[:, 1:] = ds["outcome_forced"].values
    fig, ax = plt.subplots(figsize=(1.0 + 0.82 * (nr + 1), 1.6 + 0.75 * nk))
    ax.imshow(img + 1, cmap=cmap, vmin=-0.5, vmax=len(codes) - 0.5, aspect="auto", origin="lower")
    full = float(ds.attrs.get("full_duration_s", 0.0))
    for a in range(nk):
        for j in range(nr + 1):
            if j == 0:
                code = int(ds["auto_outcome"][a])
                kind = str(ds["auto_stop_kind"][a].values)
                steps, t, capped, rise = (float(ds[f"auto_{v}"][a])
                                          for v in ("steps", "simulated_time", "capped", "energy_rise_relative"))
            else:
                b = j - 1
                code = int(ds["outcome_forced"][a, b])
                kind = str(ds["stop_kind"][a, b].values)
                steps, t, capped, rise = (float(ds[v][a, b])
                                          for v in ("steps", "simulated_time", "capped", "energy_rise_relative"))
                if int(ds["outcome"][a, b]) == REFUSED:
                    ax.add_patch(Rectangle((j - 0.5, a - 0.5), 1, 1, fill=False, hatch="///",
                                           edgecolor="0.35", lw=0))
            ax.text(j, a, _cell_text(code, kind, steps, t, capped, full, rise), ha="center", va="center",
                    fontsize=6)
    ax.axvline(0.5, color="k", lw=1.5)
    ones = np.flatnonzero(np.isclose(ratios, 1.0))
    edge = (ones[0] + 1.5) if ones.size else (np.searchsorted(ratios, 1.0, side="right") + 0.5)
    ax.axvline(edge, color="k", lw=1.0, ls="--")
    ax.set_xticks(range(nr + 1))
    ax.set_xticklabels(["auto"] + [f"{r:g}" for r in ratios])
    ax.set_yticks(range(nk))
    ax.set_yticklabels([f"{k:.0e}" for k in kns])
    ax.set_xlabel("dt / dt_crit  (dashed: dt_crit; right of it refused unless --allow-unstable-dt, hatched)")
    ax.set_ylabel("kn (N/m)")
    cap = ds.attrs.get("max_steps")
    ax.set_title(f"{ds.attrs.get('title', '')}\nrun: min({full:g} s, {cap} steps); cell text: outcome, steps "
                 "run (or the full duration), largest energy rise / reference energy; guard: reason @ step",
                 fontsize=8)
    handles = [Patch(facecolor=colours[c], edgecolor="0.5", label=OUTCOMES[c]) for c in (STABLE, GUARD, SILENT)]
    handles.append(Patch(facecolor="white", edgecolor="0.35", hatch="///", label="refused without the flag"))
    ax.legend(handles=handles, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=4, frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path
