#!/usr/bin/env python
"""Brick flow on the 45-degree slope: cost per body-step of the engine.

    python scripts/bench.py --bricks 500 2000 8000 --threads 1 2 --repeat 3

For each brick count: the paper's bricks (31 x 15 x 8 mm, Table 1 parameters)
start on a loose lattice with random orientations above the inclined plate
and flow down onto the horizontal plate.  After a warm-up (`--warmup` s of
simulated time, the first compilation excluded) the engine advances
`--window` s; we print the median over `--repeat` windows of: microseconds per
body-step, body-steps per second, contacts per body, the share of wall time
spent rebuilding the Verlet lists (broad phase and candidate features: the
detection that is not done every step), rebuilds per 1000 steps, the peak
resident memory of the process, and, from a few hundred steps replayed kernel
by kernel, the microseconds per body-step of the motion (drift, kick,
displacement check), of the contacts (narrow phase and contact laws, one fused
kernel) and of the force sums, the lists rebuilt (untimed) where the engine's loop
would rebuild them.  From the same replay, per body and step: the pair blocks (every
one has its odometer updated), those not proven apart whole, the groups listed for
evaluation (and of them in the dense hot copy); and how many half skins per 1000
steps the fastest body and the mean body use up: the first is the rate of the global
rebuild trigger, the second that of a per-body list refresh.
"""
from __future__ import annotations

import argparse
import math
import resource
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import tomli_w

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dembox.scenario import parse_scenario  # noqa: E402

BRICK = (0.031, 0.015, 0.008)


def rock_shape(vertices: int) -> dict:
    """A random rock (docs/shapes.md) of `vertices` corners with outer extents 26 x 20 x 16 mm,
    about the brick's volume (its equivalent diameter within 10 %), the same radius."""
    return {"type": "random_rock", "size": [0.026, 0.02, 0.016], "vertices": int(vertices), "radius": 0.001,
            "seed": 1}


def slope_scenario(n: int, seed: int = 1, dt: float | str = "auto", skin: float | None = None,
                   walls: bool = False, shape: dict | None = None) -> dict:
    """n bricks on a lattice above a 45° plate joined to a horizontal plate at x = 0.

    The lattice has 8 rows along the slope and 8 layers; its width across the
    slope grows with n, so that every n flows the same way per brick (the same
    depth, the same collisions) but for the bricks on the two free sides of the
    strip, a quarter of them at 500 bricks (8 columns) and 2 % at 8000.  walls:
    two vertical side walls along the flow, 4 mm beyond the lattice's sides (a
    channel): the side bricks then lean on a wall instead of spreading, and the
    cost per body-step at different n measures the scaling of the engine, not a
    different flow."""
    rng = np.random.default_rng(seed)
    spacing = 0.036
    along = 8                                         # rows along the slope
    layers = 8
    across = max(1, math.ceil(n / (along * layers)))  # columns across the slope (z)
    bodies = []
    s = math.sqrt(0.5)
    down = np.array([s, -s, 0.0])       # down the slope
    normal = np.array([s, s, 0.0])      # out of the slope
    base = np.array([-0.6, 0.6, 0.0])   # a point of the slope
    for k in range(n):
        col, rest = divmod(k, along * layers)         # fill column by column across the slope
        layer, row = divmod(rest, along)
        p = (base + down * (row * spacing) + normal * (0.03 + layer * spacing)
             + np.array([0.0, 0.0, (col - (across - 1) / 2) * spacing]))
        p += rng.uniform(-0.002, 0.002, 3)
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        bodies.append({"shape": "brick", "material": "brick", "position": [float(x) for x in p],
                       "orientation": [float(x) for x in q]})
    width = across * spacing + 1.0
    return {
        "format": 1, "title": f"bench: {n} bricks flowing down a 45 degree slope",
        "simulation": {"dt": dt, "duration": 10.0, "gravity": [0.0, -9.81, 0.0], "seed": seed,
                       **({"skin": skin} if skin else {})},
        "output": {"file": "bench.h5", "snapshot_every": 0.01, "checkpoint_every": 1.0},
        "materials": {"brick": {"density": 1700.0}, "forex": {"density": 1400.0}},
        "interactions": [
            {"pair": ["brick", "forex"], "kn": 1.0e5, "en2": 0.53, "kt_kn": 0.42, "mu": 0.46},
            {"pair": ["brick", "brick"], "kn": 1.0e5, "en2": 0.13, "kt_kn": 0.27, "mu": 0.86}],
        "shapes": {"brick": shape or {"type": "box", "size": list(BRICK), "radius": 0.001}},
        "bodies": bodies,
        "supports": [
            {"name": "slope", "type": "rectangle", "material": "forex", "origin": [-3 * s, 3 * s, -width / 2],
             "u": [3 * s, -3 * s, 0.0], "v": [0.0, 0.0, width], "radius": 0.001},
            {"name": "runout", "type": "rectangle", "material": "forex", "origin": [0.0, 0.0, -width / 2],
             "u": [3.0, 0.0, 0.0], "v": [0.0, 0.0, width], "radius": 0.001}]
        + ([{"name": f"wall_{side}", "type": "rectangle", "material": "forex",
             "origin": [-3 * s, -0.2, sign * (across * spacing / 2 + 0.004 + 0.001)],
             "u": [3 + 3 * s, 0.0, 0.0], "v": [0.0, 3 * s + 0.4, 0.0], "radius": 0.001}
            for side, sign in (("left", -1.0), ("right", 1.0))] if walls else []),
    }


def step_phases(sim, n_steps: int) -> dict:
    """Seconds per body-step of each phase of a step, from the kernels of the step loop
    called one by one (loop.step_kernels: its phases), with the lists rebuilt (untimed) where the loop would:
    motion (drift, kick, displacement check) and contacts (narrow phase: the
    closest candidate feature of every group, and the contact laws; fused in one
    kernel), force sums.  Then the same steps again, untimed, counting what the
    contacts kernel visits (listed_groups) and how fast the bodies use up their half
    skin (counting between the timed calls would cool the caches they use)."""
    snapshot = sim.checkpoint()
    t = _replay(sim, n_steps, timed=True)
    sim.restore(snapshot)
    tally, pace = _replay(sim, n_steps, timed=False)
    sim.restore(snapshot)
    n = sim.model.nfree
    out = {f"us_{k}": 1e6 * v / (n_steps * n) for k, v in t.items()}
    out.update({f"{k}_per_body": v / (n_steps * n) for k, v in tally.items() if k != "rebuilds"})
    out["phase_rebuilds"] = tally.get("rebuilds", 0)
    out["phase_steps"] = n_steps
    # half skins used per 1000 steps: by the fastest body (the global trigger's rebuild
    # rate, up to the bounds' slack) and by the mean body (a per-body refresh's rate)
    out.update({f"half_skins_per_1000_{k}": 1000.0 * v / n_steps for k, v in pace.items()})
    return out


def _replay(sim, n_steps: int, timed: bool):
    """n_steps steps of the step loop's kernels called one by one, the lists rebuilt where
    Simulation.advance would rebuild them; timed: the seconds of each phase, else the
    counts (listed_groups, summed over the steps) and the pace of the bodies."""
    from dembox.engine import loop

    geo, st, law = sim.model.geometry, sim.state, sim.law
    phases = loop.step_kernels(sim.parallel, sim.edges)
    nfree = sim.model.nfree
    t = {"motion": 0.0, "contacts": 0.0, "sums": 0.0}
    tally = {}
    pace = {"fastest": 0.0, "mean": 0.0}
    params = sim.step_params()
    sim._hot_enter()        # the kernels as Simulation.advance runs them (the hot groups' copy)
    groups, verlet, scratch = sim.contact_set(), sim.verlet(), sim.scratch()
    for _ in range(n_steps):
        if not timed:
            for k, v in listed_groups(sim).items():
                tally[k] = tally.get(k, 0) + v
        t0 = time.perf_counter()
        phases.drift(geo, st, params)
        t1 = time.perf_counter()
        phases.evaluate_contacts(geo, law, st, groups.contacts, groups.hot, groups.features, groups.pairs, params,
                                 verlet, scratch)
        t2 = time.perf_counter()
        phases.accumulate_forces(geo, st, groups.contacts, groups.hot, groups.pairs)
        t3 = time.perf_counter()
        phases.kick_and_check(geo, st, params, verlet, scratch)
        t4 = time.perf_counter()
        t["motion"] += (t1 - t0) + (t4 - t3)
        t["contacts"] += t2 - t1
        t["sums"] += t3 - t2
        if not timed:
            # how fast the bodies use up their half skin: the global trigger follows the
            # fastest, a per-body refresh would follow each one (step bound / (skin / 2))
            ratio = sim.travel[:nfree, 1] / sim.move_limit[:nfree]
            pace["fastest"] += float(np.max(ratio))
            pace["mean"] += float(np.mean(ratio))
        if np.any((sim.moved[:nfree] > sim.move_limit[:nfree]) & (sim.active[:nfree] != 0)):
            # rebuild where Simulation.advance would (untimed: the rebuilds are timed in
            # the windows), so that the groups listed are those of the real loop
            sim._hot_leave()
            sim.rebuild()
            loop.displacement_since_rebuild(geo, st, sim.verlet(), sim.dt)
            sim._hot_enter()
            groups, verlet, scratch = sim.contact_set(), sim.verlet(), sim.scratch()
            tally["rebuilds"] = tally.get("rebuilds", 0) + 1
    sim._hot_leave()
    return t if timed else (tally, pace)


def listed_groups(sim) -> dict:
    """What the next contacts kernel will visit (loop's evaluate_chunk tests, in numpy,
    outside the timed calls): every pair block (its odometer), the blocks not proven apart
    whole (their summaries), and the groups listed for evaluation, from the dense hot copy
    and from the (spread) group arrays.  The limit is the odometer before this step's
    bound is added, so the counts can fall short by the groups within one step of it."""
    pairs, c, hot = sim.pairs, sim.contacts_, sim.hot
    limit = pairs.travel * (1.0 + 1.0e-12) + 1.0e-15
    npair = pairs.body_i.shape[0]
    whole_apart = pairs.gap_ref > limit
    cold_apart = whole_apart | (pairs.cold_gap > limit)
    block_of_group = np.repeat(np.arange(npair), np.diff(pairs.start))
    block_of_hot = np.repeat(np.arange(npair), np.diff(pairs.hot_start))
    cold_listed = ~cold_apart[block_of_group] & ~(c.gap_ref > limit[block_of_group])
    hot_listed = ~whole_apart[block_of_hot] & ~(hot.gap_ref > limit[block_of_hot]) if block_of_hot.shape[0] \
        else np.zeros(0, bool)
    return {"blocks": npair, "open_blocks": int(np.count_nonzero(~whole_apart)),
            "listed_cold": int(np.count_nonzero(cold_listed)), "listed_hot": int(np.count_nonzero(hot_listed)),
            "touching": int(np.count_nonzero(c.kind != 0) + np.count_nonzero(hot.kind != 0))}


def measure(n: int, threads: int, warmup: float, window: float, repeat: int, skin=None, walls=False,
            shape=None):
    import numba

    from dembox.engine.simulation import Simulation
    from dembox.model import build_model

    numba.set_num_threads(threads)
    model = build_model(parse_scenario(tomli_w.dumps(slope_scenario(n, skin=skin, walls=walls, shape=shape)),
                                       source="<bench>"))
    sim = Simulation(model)
    sim.initialise()
    dt = sim.dt
    rebuild_time = [0.0]
    original = sim.rebuild

    def timed_rebuild():
        t0 = time.perf_counter()
        original()
        rebuild_time[0] += time.perf_counter() - t0

    sim.rebuild = timed_rebuild
    sim.advance(int(round(warmup / dt)))
    rows = []
    steps = max(1, int(round(window / dt)))
    for _ in range(repeat):
        rebuild_time[0] = 0.0
        r0 = sim.rebuilds
        t0 = time.perf_counter()
        sim.advance(steps)
        wall = time.perf_counter() - t0
        rows.append({"us_per_body_step": 1e6 * wall / (steps * n),
                     "body_steps_per_s": steps * n / wall,
                     "contacts_per_body": sim.n_contacts / n,
                     "rebuild_share": rebuild_time[0] / wall,
                     "rebuilds_per_1000_steps": 1000.0 * (sim.rebuilds - r0) / steps})
    med = {k: statistics.median(r[k] for r in rows) for k in rows[0]}
    # where a step's time goes, outside the lists: the kernels of one step called one by one
    med.update(step_phases(sim, min(steps, 400)))
    med["peak_rss_MB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    med["dt"] = dt
    med["t_end"] = sim.time
    med["groups_per_body"] = sim.contacts_.body_i.shape[0] / n
    med["features_per_body"] = sim.features.ftype.shape[0] / n
    return med


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bricks", type=int, nargs="+", default=[500, 2000, 8000])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--warmup", type=float, default=0.15, help="s of simulated time before measuring")
    ap.add_argument("--window", type=float, default=0.02, help="s of simulated time per measurement")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--skin", type=float, default=None, help="Verlet skin (m); default: the engine's")
    ap.add_argument("--rock-vertices", type=int, nargs="+", default=None,
                    help="instead of bricks: random rocks of these vertex counts (rock_shape), one row each; "
                         "0 stands for the brick")
    ap.add_argument("--walls", action="store_true",
                    help="side walls along the flow (a channel): no free sides, the same flow per brick at every n")
    args = ap.parse_args(argv)
    # compile once outside the measurements
    measure(20, 1, 0.001, 0.001, 1)
    shapes_run = [(None, "brick")] if not args.rock_vertices else [
        (None if v == 0 else rock_shape(v), "brick" if v == 0 else f"rock{v}") for v in args.rock_vertices]
    print(f"{'shape':>7} {'bricks':>7} {'threads':>7} {'us/body-step':>13} {'body-steps/s':>13} {'contacts/body':>13} "
          f"{'rebuild %':>9} {'rebuilds/1000':>13} {'peak MB':>8} {'dt':>9} {'t_end':>6} {'groups/body':>11} "
          f"{'feats/body':>10} {'motion':>7} {'contacts':>8} {'sums':>6} {'blocks/body':>11} {'open blocks':>11} "
          f"{'listed/body':>11} {'of them hot':>11} {'fastest':>8} {'mean':>6}")
    for shape, label in shapes_run:
        for n in args.bricks:
            for th in args.threads:
                m = measure(n, th, args.warmup, args.window, args.repeat, args.skin, args.walls, shape)
                print(f"{label:>7} {n:7d} {th:7d} {m['us_per_body_step']:13.3f} {m['body_steps_per_s']:13.3e} "
                      f"{m['contacts_per_body']:13.2f} {100 * m['rebuild_share']:9.1f} "
                      f"{m['rebuilds_per_1000_steps']:13.1f} {m['peak_rss_MB']:8.0f} {m['dt']:9.2e} "
                      f"{m['t_end']:6.3f} {m['groups_per_body']:11.1f} {m['features_per_body']:10.1f} "
                      f"{m['us_motion']:7.3f} {m['us_contacts']:8.3f} {m['us_sums']:6.3f} {m['blocks_per_body']:11.2f} "
                      f"{m['open_blocks_per_body']:11.2f} {m['listed_cold_per_body'] + m['listed_hot_per_body']:11.2f} "
                      f"{m['listed_hot_per_body']:11.2f} {m['half_skins_per_1000_fastest']:8.1f} "
                      f"{m['half_skins_per_1000_mean']:6.1f}", flush=True)


if __name__ == "__main__":
    main()
