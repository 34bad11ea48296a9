#!/usr/bin/env python
"""Where a step's time goes on a real state: the checkpoint of a run file.

    python scripts/profile_checkpoint.py paper_ordered_40l.h5 --threads 2 --steps 300

Restores the run's last checkpoint (the scenario stored in the file), advances
`--steps` steps once to warm up (compilation excluded), then `--repeat` times
`--steps` steps from the same checkpoint, and prints the median µs per body-step
of the whole step, of each kernel of a step called one by one (scripts/bench.py
step_phases), and the contact groups per body by kind: touching, within reach of
a feature but not a contact, apart and skipped.  Nothing is written to the run
file.  `--sha` prints a SHA-1 of the state after the steps (positions,
orientations, velocities, contact history), to compare two engines bit for bit.
`--classes` times the contact kernel (serial, dt = 0, the state left as it is) on one
class of groups at a time, all others marked apart: ns per group of the touching and
the within-reach (not proven apart, not touching) vertex and edge-edge groups.
"""
from __future__ import annotations

import argparse
import hashlib
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))


def load(path):
    from dembox.engine.simulation import Simulation
    from dembox.model import build_model
    from dembox.scenario import parse_scenario
    from dembox.store import read_run

    run = read_run(path)
    try:
        text = run.scenario_text
        ck = run.load_checkpoint()
    finally:
        run.close()
    scenario = parse_scenario(text, source=str(path))
    model = build_model(scenario)
    sim = Simulation(model)
    sim.restore(ck)
    return sim, ck


def state_sha(sim) -> str:
    h = hashlib.sha1()
    st, c = sim.state, sim.contacts_
    for a in (st.pos, st.quat, st.vel, st.angmom, c.fn, c.ft, c.overlap, c.kind):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def group_census(sim) -> dict:
    """Groups per free body: all, touching, apart and proven apart now (skipped at the
    next step), the rest (evaluated: within reach or with no useful bound)."""
    c = sim.contacts_
    n = sim.model.nfree
    touching = c.kind != 0
    apart = c.gap_ref > np.repeat(sim.pairs.travel, np.diff(sim.pairs.start)) * (1.0 + 1e-12) + 1e-15
    edge = c.side == 2
    return {"groups": c.body_i.size / n, "touching": touching.sum() / n, "skipped": apart.sum() / n,
            "evaluated_not_touching": (~touching & ~apart).sum() / n,
            "edge_edge": edge.sum() / n, "edge_edge_evaluated_not_touching": (edge & ~touching & ~apart).sum() / n}


def class_costs(sim, reps: int = 7) -> dict:
    """ns per group of the contact kernel on each class of groups alone (see the module
    docstring).  Apart groups are not timed: once evaluated they get a gap bound and
    are skipped at the next call."""
    from dembox.engine import loop
    from dembox.engine.records import StepParams
    geo, st, c, f, law = sim.model.geometry, sim.state, sim.contacts_, sim.features, sim.law
    n = sim.model.nfree
    # the serial contacts kernel, dt 0, skipping on (as before the kernels had variants)
    phases = loop.step_kernels(False, sim.edges)
    params = StepParams(0.0, sim.model.gravity, True)
    apart = c.gap_ref > np.repeat(sim.pairs.travel, np.diff(sim.pairs.start)) * (1.0 + 1e-12) + 1e-15
    touching = c.kind != 0
    edge = c.side == 2
    saved, saved_pairs, saved_travel = c.gap_ref.copy(), sim.pairs.gap_ref.copy(), sim.pairs.travel.copy()
    out = {}
    classes = {"none": np.zeros_like(touching), "touching vertex": touching & ~edge,
               "touching edge-edge": touching & edge, "within reach vertex": ~touching & ~apart & ~edge,
               "within reach edge-edge": ~touching & ~apart & edge}
    base = 0.0
    for name, mask in classes.items():
        walls = []
        for _ in range(reps):
            c.gap_ref[:] = np.where(mask, -np.inf, np.inf)
            sim.pairs.gap_ref[:] = np.where(np.add.reduceat(mask, sim.pairs.start[:-1]) > 0, -np.inf, np.inf)
            t0 = time.perf_counter()
            phases.evaluate_contacts(geo, law, st, c, sim.hot, f, sim.pairs, params, sim.verlet(), sim.scratch())
            walls.append(time.perf_counter() - t0)
        wall = statistics.median(walls)
        if name == "none":
            base = wall
        else:
            out[name] = (mask.sum() / n, 1e9 * (wall - base) / max(1, mask.sum()))
    c.gap_ref[:] = saved
    sim.pairs.gap_ref[:] = saved_pairs
    sim.pairs.travel[:] = saved_travel
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_file")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--sha", action="store_true")
    p.add_argument("--classes", action="store_true")
    a = p.parse_args(argv)
    import numba

    from bench import step_phases

    numba.set_num_threads(a.threads)
    sim, ck = load(a.run_file)
    n = sim.model.nfree
    print(f"{a.run_file}: t = {sim.time:.6g} s, step {sim.step}, {n} free bodies, threads {a.threads}")
    sim.advance(a.steps)            # compiles, and gives the groups a gap bound
    census = group_census(sim)
    if a.sha:
        print("sha after", a.steps, "steps:", state_sha(sim))
    walls = []
    for _ in range(a.repeat):
        sim.restore(ck)
        r0 = sim.rebuilds
        t0 = time.perf_counter()
        sim.advance(a.steps)
        walls.append(time.perf_counter() - t0)
        rebuilds = sim.rebuilds - r0
    phases = step_phases(sim, min(a.steps, 200))
    us = 1e6 * statistics.median(walls) / (a.steps * n)
    print(f"step: {us:.3f} us/body-step (median of {a.repeat}: "
          + ", ".join(f"{1e6 * w / (a.steps * n):.3f}" for w in walls) + f"), rebuilds {rebuilds}")
    print("phases (us/body-step): " + ", ".join(f"{k[3:]} {v:.3f}" for k, v in phases.items()))
    print("groups per body: " + ", ".join(f"{k} {v:.1f}" for k, v in census.items()))
    if a.classes:
        for name, (per_body, ns) in class_costs(sim).items():
            print(f"  {name:24s} {per_body:6.1f} per body  {ns:8.1f} ns per group (serial)")


if __name__ == "__main__":
    main()
