#!/usr/bin/env python
"""Variants of the engine on one real state, alternating in one process.

    python scripts/checkpoint_ab.py paper_ordered_40l.h5 --variants carry,forget --steps 300 --rounds 3

Restores the run file's last checkpoint (nothing is written to it) and, for each
round, runs every variant in turn from that checkpoint for `--steps` steps,
printing µs per body-step, rebuilds, groups per body and a SHA-1 of the state
(scripts/profile_checkpoint.py state_sha); round 0 is a warm-up, the medians are
over the other rounds.  Running the variants in one process, one after the other,
compares them under the same noise of the host (compare ratios, not absolute
figures).  Variants:

* `carry`: the engine as it is (a rebuild carries over the gap bounds of the
  groups it keeps, history.transfer_history);
* `forget`: every rebuild forgets all gap bounds (the engine before session 7):
  the step after a rebuild evaluates every group; the same results;
* `cold`: no dense copy of the hot groups (Simulation.use_hot off, the engine before
  session 8): every group evaluated where it is in the contact arrays; the same results;
* `VARIANT@SKIN`: with the Verlet skin SKIN (m) instead of the scenario's, the
  lists rebuilt at once after the restore.

`--rebuild-profile` then times the parts of one list rebuild at the checkpoint
(median of 3, 1 call each): body pairs, contact groups, the history transfer,
the new contact arrays, the pair blocks.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))


def _forgetting_rebuild(original):
    def rebuild(self, removing_supports=False):
        original(self, removing_supports)
        self.contacts_.gap_ref[:] = -np.inf
        self.pairs = self._pairs_of(self.contacts_)
    return rebuild


def run_variants(sim, ck, variants, steps, rounds):
    from dembox.engine.simulation import Simulation
    from profile_checkpoint import state_sha

    n = sim.model.nfree
    skin0 = sim.skin
    original = Simulation.rebuild
    forgetting = _forgetting_rebuild(original)
    out = {}
    try:
        for r in range(rounds + 1):
            for v in variants:
                name, _, skin = v.partition("@")
                if name not in ("carry", "forget", "cold"):
                    raise SystemExit(f"unknown variant {v!r} (carry, forget, cold, VARIANT@SKIN)")
                sim.use_hot = name != "cold"
                sim.restore(ck)
                Simulation.rebuild = forgetting if name == "forget" else original
                sim.skin = float(skin) if skin else skin0
                if skin:
                    sim.rebuild()
                r0 = sim.rebuilds
                t0 = time.perf_counter()
                sim.advance(steps)
                us = 1e6 * (time.perf_counter() - t0) / (n * steps)
                if r > 0:
                    out.setdefault(v, []).append(us)
                print(f"round {r} {v:16s} {us:7.3f} us/body-step  rebuilds {sim.rebuilds - r0}  "
                      f"groups/body {sim.contacts_.body_i.size / n:6.1f}  sha {state_sha(sim)[:10]}", flush=True)
    finally:
        Simulation.rebuild = original
        sim.skin = skin0
        sim.use_hot = True
    return out


def rebuild_profile(sim):
    from dembox.engine import broad_phase, groups, history
    from dembox.engine.simulation import uninitialised_contacts

    geo, st = sim.model.geometry, sim.state
    n = sim.model.nfree

    def timed(label, f):
        walls = []
        for _ in range(3):
            t0 = time.perf_counter()
            result = f()
            walls.append(time.perf_counter() - t0)
        w = statistics.median(walls)
        print(f"  {label:22s} {1e3 * w:8.1f} ms  {1e6 * w / n:7.1f} us/body")
        return result

    sim.rebuild()
    timed("whole rebuild", sim.rebuild)
    pi, pj = timed("body pairs", lambda: broad_phase.body_pairs(geo, st.pos, st.world_vertices, st.world_normals,
                                                                 sim.skin, sim.active, st.rot, parallel=sim.parallel))
    g = timed("contact groups", lambda: groups.build_groups(geo, st, sim.skin, pi, pj, sim.group_workspace,
                                                             parallel=sim.parallel))
    new = timed("new contact arrays", lambda: uninitialised_contacts(g.body_i.shape[0]))
    for name in g._fields[:-1]:
        getattr(new, name)[:] = getattr(g, name)
    feats = g.features
    old = sim.contacts_
    energy = sim.energy_acc.copy()
    timed("history transfer", lambda: history.transfer_history(old, old.body_i.shape[0], new, sim.law, geo, energy,
                                                                  sim.features, feats, sim.pairs.start,
                                                                  sim.pairs.travel,
                                                                  np.zeros(new.body_i.shape[0], np.int64),
                                                                  np.zeros(old.body_i.shape[0], np.int8),
                                                                  sim.parallel))
    timed("pair blocks", lambda: sim._pairs_of(new))
    print(f"  {pi.shape[0]} body pairs, {g[0].shape[0]} groups, {g[8].shape[0]} candidate features")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_file")
    p.add_argument("--variants", default="carry,forget")
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--rebuild-profile", action="store_true")
    a = p.parse_args(argv)
    import numba

    from profile_checkpoint import load

    numba.set_num_threads(a.threads)
    sim, ck = load(a.run_file)
    print(f"{a.run_file}: t = {sim.time:.6g} s, step {sim.step}, {sim.model.nfree} free bodies, "
          f"threads {a.threads}")
    sim.advance(20)                 # compiles
    out = run_variants(sim, ck, [v.strip() for v in a.variants.split(",") if v.strip()], a.steps, a.rounds)
    for v, walls in out.items():
        print(f"{v:16s} median {statistics.median(walls):7.3f} us/body-step  ("
              + ", ".join(f"{w:.3f}" for w in walls) + ")")
    if a.rebuild_profile:
        sim.restore(ck)
        sim.advance(20)
        print("one list rebuild:")
        rebuild_profile(sim)


if __name__ == "__main__":
    main()
