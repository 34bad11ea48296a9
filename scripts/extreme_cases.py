#!/usr/bin/env python
"""Extreme cases of the engine, at full length (the short versions are tests/test_extreme.py).

    python scripts/extreme_cases.py                      # every case but the 1000-brick one
    python scripts/extreme_cases.py stacks --duration 10 # 1000 bricks at rest for 10 s
    python scripts/extreme_cases.py impact column --threads 2

Cases (each prints its measurements; docs/physics.md explains the rules):
* impact   a brick at 30 m/s on forex, flat and 20 random orientations: peak overlap,
           energy kept, energy gained at any step (none), lowest core point;
* collide  brick against brick at 30 m/s, 20 random pairs: momentum, energy, overlap;
* violent  60 m/s: the run stops with "deeper than the sum of the radii";
* stiff    kn = 1e9 N/m: a flat drop from 10 cm (dt = "auto": en2), a tilted one;
* slender  a 40 x 20 x 1 mm plate and a 40 x 1 x 1 mm needle dropped onto forex;
* column   20 bricks stacked flat for 5 s, offset by up to 0.1 mm, and exactly aligned
           (the known limitation of coincident corners);
* stacks   1000 bricks in crossed stacks (10 x 10 towers of 5 layers of 2) at rest for
           --duration s (10 by default; about 1.1e9 body-steps: half an hour on 1 core);
* leave    a brick slides off a 10 cm plate and falls for 10 s beside 3 resting ones.
"""
from __future__ import annotations

import argparse
import io
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import tomli_w

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dembox.engine.simulation import EngineError, Simulation  # noqa: E402
from dembox.model import build_model  # noqa: E402
from dembox.run import RunError, run_scenario  # noqa: E402
from dembox.scenario import parse_scenario  # noqa: E402

G = 9.81
BRICK = [0.031, 0.015, 0.008]
BRICK_SUPPORT = dict(kn=1.0e5, en2=0.53, kt_kn=0.42, mu=0.46)
BRICK_BRICK = dict(kn=1.0e5, en2=0.13, kt_kn=0.27, mu=0.86)


def doc(bodies, *, duration=1.0, gravity=(0.0, -G, 0.0), brick_support=BRICK_SUPPORT, brick_brick=True,
        floor_size=2.0, shapes=None, **simulation):
    sim = {"dt": "auto", "duration": duration, "gravity": list(gravity), "seed": 1}
    sim.update(simulation)
    d = {"format": 1, "title": "extreme case", "simulation": sim,
         "output": {"file": "extreme.h5", "snapshot_every": 1.0e-3, "checkpoint_every": 0.1},
         "materials": {"brick": {"density": 1700.0}, "forex": {"density": 1400.0}},
         "interactions": [], "shapes": shapes or {"brick": {"type": "box", "size": BRICK, "radius": 0.001}},
         "bodies": bodies, "supports": []}
    if brick_support is not None:
        d["interactions"].append({"pair": ["brick", "forex"], **brick_support})
        d["supports"].append({"name": "floor", "type": "rectangle", "material": "forex",
                              "origin": [-floor_size / 2, 0.0, -floor_size / 2], "u": [floor_size, 0.0, 0.0],
                              "v": [0.0, 0.0, floor_size], "radius": 0.001})
    if brick_brick:
        d["interactions"].append({"pair": ["brick", "brick"], **BRICK_BRICK})
    return d


def scenario(d):
    return parse_scenario(tomli_w.dumps(d), source="<extreme_cases>")


def simulation(d) -> Simulation:
    sim = Simulation(build_model(scenario(d)))
    sim.initialise()
    return sim


def mechanical(sim) -> float:
    e = sim.energies()
    return e["kinetic"] + e["potential"] + e["elastic"]


def random_quat(rng):
    q = rng.normal(size=4)
    return (q / np.linalg.norm(q)).tolist()


def brick(position, velocity=(0.0, 0.0, 0.0), orientation=None, **extra):
    b = {"shape": "brick", "material": "brick", "position": [float(x) for x in position],
         "velocity": [float(x) for x in velocity], **extra}
    if orientation is None:
        b["orientation_deg"] = [90.0, 0.0, 0.0]
    else:
        b["orientation"] = orientation
    return b


def touching_height(q) -> float:
    """Height of the centre of a brick of orientation q that touches the floor."""
    from dembox.engine import loop
    sim = Simulation(build_model(scenario(doc([brick([0.0, 1.0, 0.0], orientation=q)], brick_brick=False))))
    loop.update_world_geometry(sim.model.geometry, sim.state, 0, sim.model.nbody)
    return 1.0 - float(sim.state.world_vertices[:sim.model.geometry.vert_start[1], 1].min()) + 0.002


def bounce(sim, steps_after=200, max_steps=400000):
    """Step through the first contact of body 0 and a little after."""
    mech0 = mechanical(sim)
    nv = sim.model.geometry.vert_start[1]
    touched, v_in, h_max, gain, lowest = False, None, 0.0, -math.inf, math.inf
    for _ in range(max_steps):
        v_prev = sim.state.vel[0].copy()
        sim.advance(1)
        gain = max(gain, mechanical(sim) - mech0)
        lowest = min(lowest, float(sim.state.world_vertices[:nv, 1].min()))
        if sim.n_contacts:
            if not touched:
                touched, v_in = True, v_prev
            h_max = max(h_max, float(sim.contacts()["overlap"].max()))
        elif touched:
            v_out = sim.state.vel[0].copy()
            sim.advance(steps_after)
            return dict(v_in=v_in, v_out=v_out, h_max=h_max, gain=gain, lowest=lowest,
                        kept=mechanical(sim) / mech0, clear=float(sim.state.world_vertices[:nv, 1].min()))
    raise RuntimeError("the contact did not end")


# ----------------------------------------------------------------------------- cases
def case_impact(args):
    print("impact: a brick at 30 m/s on forex (kn = 1e5, r_i + r_j = 2 mm)")
    r = bounce(simulation(doc([brick([0.0, 0.0055, 0.0], [0.0, -30.0, 0.0])], brick_brick=False)))
    print(f"  flat: peak overlap {r['h_max'] * 1e3:.2f} mm, lowest core point {r['lowest'] * 1e3:.2f} mm, "
          f"(v_out/v_in)^2 = {(r['v_out'] @ r['v_out']) / (r['v_in'] @ r['v_in']):.4f} (en2 = 0.53), "
          f"energy gained at any step {r['gain']:.2e} J")
    rng = np.random.default_rng(0)
    rows = []
    for _ in range(20):
        r = bounce(simulation(doc([brick([0.0, 0.025, 0.0], [0.0, -30.0, 0.0], random_quat(rng))],
                                  brick_brick=False)))
        rows.append((r["h_max"], r["kept"], r["gain"], r["lowest"], r["clear"]))
    a = np.array(rows)
    print(f"  20 random orientations: peak overlap {a[:, 0].min() * 1e3:.2f}-{a[:, 0].max() * 1e3:.2f} mm, "
          f"energy kept {a[:, 1].min():.3f}-{a[:, 1].max():.3f}, largest gain at any step {a[:, 2].max():.2e} J, "
          f"lowest core point {a[:, 3].min() * 1e3:.2f} mm, all clear above the plate after: {bool(np.all(a[:, 4] > 0))}")


def case_collide(args):
    print("collide: brick against brick at 30 m/s, no gravity")
    rng = np.random.default_rng(1)
    rows = []
    for _ in range(20):
        sim = simulation(doc([brick([-0.04, 0.0, 0.0], [30.0, 0.0, 0.0], random_quat(rng)),
                              brick([0.0, rng.uniform(-0.005, 0.005), 0.0], orientation=random_quat(rng))],
                             gravity=(0.0, 0.0, 0.0), brick_support=None))
        m = sim.model.geometry.mass[:2, None]
        p0 = np.sum(m * sim.state.vel[:2], axis=0)
        ke0 = sim.energies()["kinetic"]
        touched, h_max, worst = False, 0.0, 0.0
        for _ in range(1000):
            sim.advance(2)
            worst = max(worst, mechanical(sim) / ke0)
            if sim.n_contacts:
                touched = True
                h_max = max(h_max, float(sim.contacts()["overlap"].max()))
            elif touched:
                break
        dp = np.linalg.norm(np.sum(m * sim.state.vel[:2], axis=0) - p0) / np.linalg.norm(p0)
        rows.append((h_max, sim.energies()["kinetic"] / ke0, worst, dp, sim.state.pos[1, 0] - sim.state.pos[0, 0]))
    a = np.array(rows)
    print(f"  peak overlap {a[:, 0].min() * 1e3:.2f}-{a[:, 0].max() * 1e3:.2f} mm, kinetic energy kept "
          f"{a[:, 1].min():.3f}-{a[:, 1].max():.3f}, largest (mechanical / initial) {a[:, 2].max():.6f}, "
          f"momentum error {a[:, 3].max():.1e}, passed through each other: {int(np.sum(a[:, 4] <= 0))}")


def case_violent(args):
    print("violent: 60 m/s on forex")
    d = doc([brick([0.0, 0.025, 0.0], [0.0, -60.0, 0.0], random_quat(np.random.default_rng(0)))],
            brick_brick=False, duration=0.01)
    with tempfile.TemporaryDirectory() as tmp:
        try:
            run_scenario(scenario(d), Path(tmp) / "violent.h5", quiet=True)
            print("  ran to the end (no deep contact lost)")
        except RunError as exc:
            print(f"  exit status {exc.exit_code}: {exc}")


def case_stiff(args):
    print("stiff: kn = 1e9 N/m, dt = \"auto\"")
    law = dict(BRICK_SUPPORT, kn=1.0e9)
    t0 = time.perf_counter()
    sim = simulation(doc([brick([0.0, 0.105, 0.0])], brick_support=law, brick_brick=False))
    r = bounce(sim, max_steps=3_000_000)
    print(f"  flat drop from 10 cm: dt = {sim.dt:.3e} s (critical {sim.model.time_step.critical:.3e}), "
          f"(v_out/v_in)^2 = {(r['v_out'] @ r['v_out']) / (r['v_in'] @ r['v_in']):.4f}, peak overlap "
          f"{r['h_max'] * 1e6:.1f} um, gain {r['gain']:.1e} J, {sim.step} steps in {time.perf_counter() - t0:.1f} s")
    q = random_quat(np.random.default_rng(2))
    sim = simulation(doc([brick([0.0, touching_height(q) + 1.0e-4, 0.0], [0.0, -1.4, 0.0], q)],
                         brick_support=law, brick_brick=False))
    mech0, worst = mechanical(sim), -math.inf
    for _ in range(100):
        sim.advance(1000)
        worst = max(worst, mechanical(sim) - mech0)
    print(f"  tilted, 1.4 m/s from 0.1 mm above the plate, {sim.time * 1e3:.1f} ms: finite {bool(np.all(np.isfinite(sim.state.pos)))}, "
          f"largest gain {worst:.1e} J, dissipated {sim.energies()['dissipated']:.2e} J")


def case_slender(args):
    print("slender: dropped from 2.5 cm onto forex, radius 0.2 mm")
    for name, size, duration in (("plate", [0.04, 0.02, 0.001], 1.0), ("needle", [0.04, 0.001, 0.001], 0.5)):
        d = doc([{"shape": name, "material": "brick", "position": [0.0, 0.025, 0.0],
                  "orientation": random_quat(np.random.default_rng(2)), "angular_velocity": [3.0, -2.0, 5.0]}],
                shapes={name: {"type": "box", "size": size, "radius": 0.0002}}, brick_brick=False,
                duration=duration)
        t0 = time.perf_counter()
        sim = simulation(d)
        mech0 = mechanical(sim)
        nv = sim.model.geometry.vert_start[1]
        worst, lowest = -math.inf, math.inf
        steps = int(round(duration / sim.dt))
        for _ in range(200):
            sim.advance(steps // 200)
            worst = max(worst, mechanical(sim) - mech0)
            lowest = min(lowest, float(sim.state.world_vertices[:nv, 1].min()))
        print(f"  {name} {size}: dt = {sim.dt:.2e} s, after {sim.time:.2f} s kinetic energy "
              f"{sim.energies()['kinetic']:.1e} J, height {sim.state.pos[0, 1] * 1e3:.4f} mm (rest: 1.5 mm), "
              f"{sim.n_contacts} contacts, largest gain {worst:.1e} J, lowest core point {lowest * 1e3:.3f} mm, "
              f"wall {time.perf_counter() - t0:.1f} s")


def column(offset, n=20):
    rng = np.random.default_rng(4)
    bodies = []
    for k in range(n):
        dx, dz = rng.uniform(-offset, offset, 2)
        bodies.append(brick([dx, 0.005 + 0.008 * k - 1e-7 * (k + 1), dz]))
    return bodies


def watch(sim, settle, duration, checks=50):
    sim.advance(int(round(settle / sim.dt)))
    n = sim.model.nfree
    p1, mech1 = sim.state.pos[:n].copy(), mechanical(sim)
    steps = int(round(duration / sim.dt)) // checks
    moved, top, gain = 0.0, 0.0, -math.inf
    for _ in range(checks):
        sim.advance(steps)
        d = np.linalg.norm(sim.state.pos[:n] - p1, axis=1)
        moved, top = max(moved, float(d.max())), max(top, float(d[-1]))
        gain = max(gain, mechanical(sim) - mech1)
    return moved, top, gain


def case_column(args):
    print(f"column: 20 bricks stacked flat, {args.column_duration:g} s after 0.5 s of settling")
    for label, offset in (("offsets up to 0.1 mm", 1.0e-4), ("exactly aligned", 0.0)):
        t0 = time.perf_counter()
        sim = simulation(doc(column(offset), duration=args.column_duration + 0.5))
        moved, top, gain = watch(sim, 0.5, args.column_duration)
        print(f"  {label}: top brick moved at most {top * 1e6:.2f} um (elastic compression of the column "
              f"29 um), largest rise of the mechanical energy {gain:.2e} J, kinetic energy at the end "
              f"{sim.energies()['kinetic']:.1e} J, wall {time.perf_counter() - t0:.1f} s")


def crossed_stacks(towers_x, towers_z, layers, rng, jitter=1.0e-4, yaw_deg=0.3):
    bodies = []
    for a in range(towers_x):
        for b in range(towers_z):
            cx, cz = a * 0.040, b * 0.040
            for layer in range(layers):
                y = 0.005 + 0.008 * layer - 1e-7 * (layer + 1)
                for side in (-1.0, 1.0):
                    jx, jz = rng.uniform(-jitter, jitter, 2)
                    yaw = float(rng.uniform(-yaw_deg, yaw_deg))
                    if layer % 2 == 0:
                        p, o = [cx + jx, y, cz + side * 0.00775 + jz], [90.0, yaw, 0.0]
                    else:
                        p, o = [cx + side * 0.00775 + jx, y, cz + jz], [90.0, 90.0 + yaw, 0.0]
                    bodies.append({"shape": "brick", "material": "brick", "position": [float(x) for x in p],
                                   "orientation_deg": o})
    return bodies


def case_stacks(args):
    tx, tz = (int(x) for x in args.towers.split("x"))
    bodies = crossed_stacks(tx, tz, 5, np.random.default_rng(4))
    print(f"stacks: {len(bodies)} bricks in crossed stacks at rest for {args.duration:g} s (after 0.1 s of settling)")
    t0 = time.perf_counter()
    sim = simulation(doc(bodies, duration=args.duration + 0.1, floor_size=max(2.0, 0.05 * max(tx, tz))))
    moved, top, gain = watch(sim, 0.1, args.duration, checks=20)
    wall = time.perf_counter() - t0
    print(f"  largest displacement of any brick {moved:.2e} m, largest rise of the mechanical energy {gain:.2e} J, "
          f"kinetic energy at the end {sim.energies()['kinetic']:.1e} J, {sim.n_contacts} contacts, "
          f"{sim.rebuilds} list builds, wall {wall:.0f} s "
          f"({wall / (sim.step * sim.model.nfree) * 1e6:.2f} us per body-step)")


def case_leave(args):
    print("leave: a brick slides off a 10 cm plate at 1.5 m/s and falls for 10 s; 3 bricks rest beside")
    bodies = [brick([-0.03, 0.005 - 1e-7, z], name=f"rest{k}") for k, z in enumerate((-0.03, 0.0, 0.03))]
    bodies.append(brick([0.03, 0.005 - 1e-7, 0.0], [1.5, 0.0, 0.0], name="leaver"))
    stream = io.StringIO()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        run_scenario(scenario(doc(bodies, duration=10.0, floor_size=0.1)), Path(tmp) / "leave.h5", quiet=True,
                     stream=stream)
        from dembox.store import read_run
        with read_run(Path(tmp) / "leave.h5") as run:
            pos = run.series("snapshots")["position"]
            vel = run.series("snapshots")["velocity"]
            attrs = {k: run.attrs[k] for k in ("bodies_left_domain", "bodies_left_domain_names")}
    print("  " + stream.getvalue().strip().replace("\n", "\n  "))
    print(f"  after 10 s: leaver at y = {pos[-1, 3, 1]:.1f} m, v = {vel[-1, 3, 1]:.2f} m/s (free fall: "
          f"{-G * 10:.2f} plus its start), the others moved {np.max(np.abs(pos[-1, :3] - pos[0, :3])):.1e} m; "
          f"{attrs}; wall {time.perf_counter() - t0:.1f} s")


CASES = {"impact": case_impact, "collide": case_collide, "violent": case_violent, "stiff": case_stiff,
         "slender": case_slender, "column": case_column, "stacks": case_stacks, "leave": case_leave}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("cases", nargs="*",
                   help=f"among {', '.join(CASES)} (default: all but stacks)")
    p.add_argument("--duration", type=float, default=10.0, help="stacks: seconds at rest (default 10)")
    p.add_argument("--towers", default="10x10", help="stacks: towers along x and z (default 10x10: 1000 bricks)")
    p.add_argument("--column-duration", type=float, default=5.0, help="column: seconds watched (default 5)")
    p.add_argument("--threads", type=int, default=None, help="numba threads")
    args = p.parse_args(argv)
    unknown = [c for c in args.cases if c not in CASES]
    if unknown:
        p.error(f"unknown case(s) {unknown}; choose among {', '.join(CASES)}")
    if args.threads:
        import numba
        numba.set_num_threads(args.threads)
    for name in args.cases or [c for c in CASES if c != "stacks"]:
        t0 = time.perf_counter()
        try:
            CASES[name](args)
        except EngineError as exc:
            print(f"  stopped: {exc}")
        print(f"  [{name}: {time.perf_counter() - t0:.1f} s]")
        sys.stdout.flush()


if __name__ == "__main__":
    main()
