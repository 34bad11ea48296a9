#!/usr/bin/env python
"""Where the energy budget of a run drifts: step a run file's checkpoint one step at a time.

    python scripts/energy_drift.py paper_ordered_40l.h5 --steps 100 --threads 2

Restores the run's last checkpoint (nothing is written to the file), advances `--steps`
steps one by one and prints, summed over the steps without a list rebuild:
* the drift of the budget's `total` (kinetic + potential + elastic + dissipated - added,
  docs/physics.md), which only the integration error should move;
* kn h^2 / 2 of the groups that started touching (the work a start on the loading line
  books), how many started and opened per step;
* the net energy added at hand-overs, the dissipated energy and the potential energy
  released, as rates (J/s).
A drift that matches the kn h^2 / 2 of the starts means that starts at an overlap that
was already there (take-overs) are booked as work done (the engine before hand-overs).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run_file")
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args()
    import numba

    from profile_checkpoint import load
    numba.set_num_threads(args.threads)
    sim, _ = load(args.run_file)
    geo = sim.model.geometry
    e_start = sim.energies()
    t_start = sim.time
    print(f"{args.run_file}: t = {t_start:.6g} s, {sim.model.nfree} free bodies, "
          f"{sim.contacts_.body_i.size} contact groups, dt = {sim.dt:.4g} s")
    drift = starts_energy = 0.0
    started = opened = counted = 0
    e_prev = e_start["total"]
    for _ in range(args.steps):
        c = sim.contacts_
        kind_before = c.kind.copy()
        rebuilds = sim.rebuilds
        sim.advance(1)
        total = sim.energies()["total"]
        step_drift, e_prev = total - e_prev, total
        if sim.rebuilds != rebuilds:
            continue            # the groups were renumbered: no start/open census this step
        c = sim.contacts_
        new = (kind_before == 0) & (c.kind != 0)
        kn = sim.law.kn[geo.material[c.body_i[new]], geo.material[c.body_j[new]]]
        starts_energy += float(np.sum(0.5 * kn * c.overlap[new] ** 2))
        drift += step_drift
        started += int(new.sum())
        opened += int(((kind_before != 0) & (c.kind == 0)).sum())
        counted += 1
    e_end = sim.energies()
    span = sim.time - t_start
    print(f"steps without a rebuild: {counted} of {args.steps}")
    print(f"drift of total over them: {drift:+.4e} J; kn h^2 / 2 of the starts: {starts_energy:.4e} J")
    print(f"groups per step: {started / max(counted, 1):.1f} started, {opened / max(counted, 1):.1f} opened")
    for name, key, sign in (("added at hand-overs (net)", "added", 1.0), ("dissipated", "dissipated", 1.0),
                            ("potential released", "potential", -1.0), ("total", "total", 1.0)):
        delta = sign * (e_end[key] - e_start[key])
        print(f"{name}: {delta:+.4e} J in {span * 1e3:.3f} ms ({delta / span:+.4g} J/s)")


if __name__ == "__main__":
    main()
