"""The impact matrix: single impacts of every kind at the default time step, against theory.

Each case is one free body hitting the forex floor, or two equal bodies hitting each other
head-on at equal and opposite speeds (their centre of mass at rest), with the paper's
brick/support law at a chosen en2 and kn.  The energetic restitution of the impact,

    e2 = (kinetic energy after) / (kinetic energy before)       (no gravity)
    e2 = v_out^2 / v_in^2, v at the contact level               (gravity: the drop)

is compared with

* theory where there is one: en2 itself for a sphere or a flat brick without gravity (a
  normal impact of the bilinear law gives back en2 of the energy, whatever the number of
  points that load together), and `bilinear_rebound` for the same drops with gravity;
* otherwise (a brick on a corner or an edge: rotation and friction take their share) the
  same impact at a 50 times finer step (dt_safety 0.005), the converged solution of the
  same model.

The phase of the steps against the impact changes the error: each case runs at
`PHASES` start gaps (fractions of the free-flight step), and the table keeps the worst.
`python -m dembox.accuracy.impacts` prints the table (docs/accuracy.md, "Every impact").
"""
from __future__ import annotations

import argparse
import copy
import itertools
import math
import time
from dataclasses import dataclass

import numpy as np

BRICK = (0.031, 0.015, 0.008)      # m, the paper's brick (outer size), radius 1 mm
SPHERE_RADIUS = 0.01               # m
FLOOR_TOP = 0.001                  # m, the floor's surface (core at 0, radius 1 mm)
SPEED = 1.0                        # m/s, each body's speed at the first touch
GRAVITY = 9.81                     # m/s2 (the drops)
BODIES = ("sphere", "brick_flat", "brick_edge", "brick_corner")
PARTNERS = ("support", "same")
#: start gaps as fractions of the distance flown in one step (the step's phase at the touch)
PHASES = (0.13, 0.47, 0.81)
REFERENCE_SAFETY = 0.005

#: orientation (deg, scenario convention) of each body kind: flat, on a long edge, on a corner
_ORIENTATION = {"sphere": (0.0, 0.0, 0.0), "brick_flat": (0.0, 0.0, 0.0), "brick_edge": (25.0, 0.0, 0.0),
                "brick_corner": (25.0, 0.0, 35.0)}


def bilinear_rebound(mass, stiffness, en2, gravity, speed):
    """Energetic restitution v_out^2 / v_in^2 of a mass (kg) landing at `speed` (m/s) on a
    contact of loading stiffness `stiffness` (N/m) and unloading line en2 * stiffness
    through the origin, gravity (m/s2) pressing it in throughout: the peak overlap
    h_p = (m g + sqrt((m g)^2 + k m v^2)) / k, then (en2 k h_p^2 - 2 m g h_p) / (m v^2)
    (energy on each branch).  gravity = 0 gives en2."""
    w = mass * gravity
    h_peak = (w + math.sqrt(w * w + stiffness * mass * speed * speed)) / stiffness
    return (en2 * stiffness * h_peak * h_peak - 2.0 * w * h_peak) / (mass * speed * speed)


@dataclass(frozen=True)
class ImpactCase:
    body: str            # BODIES
    partner: str         # PARTNERS: the floor, or a second body of the same kind
    gravity: bool        # with gravity (floor only)
    en2: float
    kn: float            # N/m

    @property
    def analytic(self) -> bool:
        """Whether theory gives the restitution (a normal impact of a single degree of freedom)."""
        return self.body in ("sphere", "brick_flat")

    @property
    def label(self) -> str:
        g = "gravity" if self.gravity else "no gravity"
        return f"{self.body} / {self.partner}, {g}, en2 {self.en2:g}, kn {self.kn:.0e}"


def _lowest_point(body: str) -> float:
    """How far the body's lowest point is below its centre in its orientation (m)."""
    if body == "sphere":
        return SPHERE_RADIUS
    return -_core_extent(_ORIENTATION[body], np.min) + 0.001


def case_document(case: ImpactCase, gap: float, dt_safety: float) -> dict:
    """The scenario (as a TOML document) of one impact, the bodies `gap` (m) apart from
    touching (each body `gap` from the floor, or 2 gap between the two)."""
    g = [0.0, -GRAVITY if case.gravity else 0.0, 0.0]
    law = dict(kn=case.kn, en2=case.en2, kt_kn=0.42, mu=0.46)
    shapes = {"ball": {"type": "sphere", "radius": SPHERE_RADIUS},
              "brick": {"type": "box", "size": list(BRICK), "radius": 0.001}}
    shape = "ball" if case.body == "sphere" else "brick"
    low = _lowest_point(case.body)
    orient = list(_ORIENTATION[case.body])
    speed = SPEED
    if case.gravity:                          # at the touch, SPEED: slower by g over the gap
        speed = math.sqrt(max(SPEED * SPEED - 2.0 * GRAVITY * gap, 0.0))
    doc = {"format": 1, "title": f"impact: {case.label}",
           "simulation": {"dt": "auto", "dt_safety": dt_safety, "duration": 1.0, "gravity": g, "seed": 1},
           "output": {"file": "impact.h5", "snapshot_every": 1.0, "checkpoint_every": 1.0},
           "materials": {"brick": {"density": 1700.0}, "forex": {"density": 1400.0}},
           "interactions": [], "shapes": shapes, "bodies": [], "supports": []}
    if case.partner == "support":
        doc["interactions"].append({"pair": ["brick", "forex"], **law})
        doc["supports"].append({"name": "floor", "type": "rectangle", "material": "forex",
                                "origin": [-1.0, 0.0, -1.0], "u": [2.0, 0.0, 0.0], "v": [0.0, 0.0, 2.0],
                                "radius": 0.001})
        doc["bodies"].append({"shape": shape, "material": "brick", "position": [0.0, FLOOR_TOP + low + gap, 0.0],
                              "orientation_deg": orient, "velocity": [0.0, -speed, 0.0]})
    else:
        doc["interactions"].append({"pair": ["brick", "brick"], **law})
        # the second body turned 90 degrees about y (crossed bricks: no corner on a corner)
        other = list(orient)
        other[1] += 90.0
        doc["bodies"].append({"shape": shape, "material": "brick", "position": [0.0, low + gap, 0.0],
                              "orientation_deg": orient, "velocity": [0.0, -speed, 0.0]})
        low_other = low if case.body in ("sphere", "brick_flat") else _upper_point(case.body, other)
        doc["bodies"].append({"shape": shape, "material": "brick", "position": [0.0, -low_other - gap, 0.0],
                              "orientation_deg": other, "velocity": [0.0, speed, 0.0]})
    return doc


def _upper_point(body: str, orient) -> float:
    """How far the brick's highest point is above its centre in orientation `orient` (m)."""
    return _core_extent(orient, np.max) + 0.001


def _core_extent(orient, pick) -> float:
    """The lowest (pick = np.min) or highest (np.max) y of the brick's core vertices turned
    by orientation_deg `orient`, about its centre (m)."""
    from ..shapes import box_shape, quat_from_euler_deg, quat_to_matrix
    R = quat_to_matrix(quat_from_euler_deg(*orient))
    core = np.asarray(box_shape("brick", list(BRICK), 0.001).vertices, float)
    return float(pick((core @ R.T)[:, 1]))


def _model(doc):
    """The model (dembox.model.build_model) of a scenario document: its time step and masses."""
    import tomli_w

    from ..model import build_model
    from ..scenario import parse_scenario
    return build_model(parse_scenario(tomli_w.dumps(copy.deepcopy(doc)), source="<impact>"))


def _simulation(doc):
    from ..engine.simulation import Simulation
    sim = Simulation(_model(doc))
    sim.initialise()
    return sim


def measure(case: ImpactCase, phase: float, dt_safety: float | None = None) -> tuple[float, float, int]:
    """(restitution, dt, steps in contact) of one impact at one phase (its start gap is
    `phase` times the distance flown in a step); dt_safety None: the default."""
    from ..scenario.model import Simulation as SimulationSpec
    safety = SimulationSpec.dt_safety if dt_safety is None else dt_safety
    dt = _model(case_document(case, 0.0, safety)).time_step.dt
    gap = phase * SPEED * dt
    sim = _simulation(case_document(case, gap, safety))
    m = float(sim.model.geometry.mass[0])
    before = sim.energies()["kinetic"]
    touched, steps, in_contact = False, 0, 0
    limit = int(200.0 / (dt * math.sqrt(case.kn / m))) + 10000
    while steps < limit:
        sim.advance(1)
        steps += 1
        n = sim.n_contacts
        if n:
            in_contact += 1
        touched |= n > 0
        if touched and n == 0:
            break
    else:
        raise RuntimeError(f"{case.label}: the impact did not end in {limit} steps")
    if not case.gravity:
        return sim.energies()["kinetic"] / before, dt, in_contact
    # a drop: the speed at the contact level, by the energy of the free flight
    y_touch = FLOOR_TOP + _lowest_point(case.body)
    y = float(sim.state.pos[0, 1])
    vy = float(sim.state.vel[0, 1])
    v_in2 = SPEED * SPEED
    v_out2 = vy * vy + 2.0 * GRAVITY * (y - y_touch)
    return v_out2 / v_in2, dt, in_contact


def reference(case: ImpactCase) -> float:
    """Theory's restitution when there is one, else the impact at dt_safety 0.005."""
    if case.analytic:
        if not case.gravity:
            return case.en2
        mass = float(_model(case_document(case, 0.0, 0.25)).geometry.mass[0])
        points = 1 if case.body == "sphere" else 4
        return bilinear_rebound(mass, points * case.kn, case.en2, GRAVITY, SPEED)
    return measure(case, 0.5, REFERENCE_SAFETY)[0]


def cases(en2s=(0.1, 0.25, 0.53, 0.9), kns=(1e4, 1e6, 1e8), bodies=BODIES, gravity=(False, True)):
    """The matrix: every body, partner, gravity (with the floor only), en2 and kn."""
    out = []
    for body, partner, grav, en2, kn in itertools.product(bodies, PARTNERS, gravity, en2s, kns):
        if grav and (partner != "support" or body not in ("sphere", "brick_flat")):
            continue
        out.append(ImpactCase(body, partner, grav, en2, kn))
    return out


def run_matrix(case_list, phases=PHASES, dt_safety=None, echo=print):
    """Each case at each phase: rows of (case, reference, worst relative error, the
    restitutions, dt, steps in contact)."""
    rows = []
    for case in case_list:
        ref = reference(case)
        results = [measure(case, p, dt_safety) for p in phases]
        e = np.array([r[0] for r in results])
        worst = float(np.max(np.abs(e - ref)) / ref)
        rows.append((case, ref, worst, e, results[0][1], max(r[2] for r in results)))
        echo(f"{case.label:55s} ref {ref:.5f}  e2 {' '.join(f'{x:.5f}' for x in e)}  "
             f"worst {100 * worst:.3f} %  ({results[0][2]} steps in contact)")
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dt-safety", type=float, default=None, help="fraction of the critical step (default: the default)")
    p.add_argument("--en2", default="0.1,0.25,0.53,0.9")
    p.add_argument("--kn", default="1e4,1e6,1e8")
    p.add_argument("--bodies", default=",".join(BODIES))
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    rows = run_matrix(cases([float(x) for x in args.en2.split(",")], [float(x) for x in args.kn.split(",")],
                            tuple(args.bodies.split(","))), dt_safety=args.dt_safety)
    worst = max(r[2] for r in rows)
    print(f"{len(rows)} cases x {len(PHASES)} phases: worst |e2 - reference| / reference = {100 * worst:.3f} % "
          f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
