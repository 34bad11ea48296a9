#!/usr/bin/env python
"""One block: the cost of a step when the scene is a single brick (issue "speed at both ends").

    python scripts/bench_one_block.py --repeat 5
    python scripts/bench_one_block.py --repeat 5 --compare /path/to/other/checkout

Cases (the paper's brick, 31 x 15 x 8 mm, Table 1 brick/support law, dt = 1e-5 s):

* rest: lying on a plate;
* slide_3: thrown along the plate at 3 m/s, a few mm above it (it lands and slides);
* fly_30: the same at 30 m/s (it flies over the plate, bouncing);
* slope_30: bouncing down a 30-degree slope of 20 m at 30 m/s, tumbling;
* run_30: slope_30 through `dembox run` (the run file, checkpoints, snapshots every
  1 ms), against run_30_bare, the same with a single snapshot: the snapshots' cost.

For each case the median over --repeat runs of the microseconds per step (the step
loop alone: Simulation.advance after a warm-up, the first compilation excluded; for the
run_* cases the whole run_scenario call), steps per second and list rebuilds per 1000
steps.  --compare DIR runs every case alternately with this checkout and with the
dembox of DIR (a git worktree of another commit), in separate processes, and prints
both medians and their ratio: this machine is noisy, compare ratios of one run.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CASES = ("rest", "slide_3", "fly_30", "slope_30", "run_30", "run_30_bare")
DT = 1.0e-5
STEPS = 20000
BRICK = [0.031, 0.015, 0.008]


def case_document(case: str) -> dict:
    """The scenario document of a case (a plain dict, tomli_w writes it)."""
    slope = case.startswith(("slope", "run"))
    doc = {
        "format": 1, "title": f"one block: {case}",
        "simulation": {"dt": DT, "duration": STEPS * DT, "gravity": [0.0, -9.81, 0.0], "seed": 1},
        "output": {"file": "one_block.h5", "snapshot_every": 1.0e-3 if case == "run_30" else STEPS * DT,
                   "checkpoint_every": 0.05},
        "materials": {"brick": {"density": 1700.0}, "forex": {"density": 1400.0}},
        "interactions": [{"pair": ["brick", "forex"], "kn": 1.0e5, "en2": 0.53, "kt_kn": 0.42, "mu": 0.46}],
        "shapes": {"brick": {"type": "box", "size": BRICK, "radius": 0.001}},
        "bodies": [], "supports": [],
    }
    if slope:
        # a 20 m plane falling 30 degrees along +x, 2 m wide; the brick starts above its top
        import math
        c, s = math.cos(math.radians(30.0)), math.sin(math.radians(30.0))
        doc["supports"].append({"name": "slope", "type": "rectangle", "material": "forex",
                                "origin": [0.0, 0.0, -1.0], "u": [20.0 * c, -20.0 * s, 0.0], "v": [0.0, 0.0, 2.0],
                                "radius": 0.001})
        doc["bodies"].append({"shape": "brick", "material": "brick", "position": [0.05, 0.02, 0.0],
                              "orientation_deg": [20.0, 10.0, 30.0], "velocity": [30.0 * c, -30.0 * s, 0.0],
                              "angular_velocity": [5.0, 0.0, 20.0]})
        return doc
    doc["supports"].append({"name": "floor", "type": "rectangle", "material": "forex", "origin": [-1.0, 0.0, -1.0],
                            "u": [2.0, 0.0, 0.0], "v": [0.0, 0.0, 2.0], "radius": 0.001})
    if case == "rest":
        doc["bodies"].append({"shape": "brick", "material": "brick", "position": [0.0, 0.0085, 0.0]})
    else:
        speed = 3.0 if case == "slide_3" else 30.0
        doc["bodies"].append({"shape": "brick", "material": "brick", "position": [-0.9, 0.012, 0.0],
                              "orientation_deg": [5.0, 0.0, 3.0], "velocity": [speed, 0.0, 0.0]})
    return doc


def measure(case: str) -> dict:
    """One measurement of a case in this process: us per step, rebuilds per 1000 steps."""
    import tomli_w

    from dembox.scenario import parse_scenario
    doc = case_document(case)
    if case.startswith("run"):
        from dembox.run import run_scenario
        with tempfile.TemporaryDirectory() as tmp:
            sc = parse_scenario(tomli_w.dumps(doc), source=f"<{case}>")
            run_scenario(sc, Path(tmp) / "warm.h5", quiet=True, stop_after_steps=200)   # compile, caches
            t0 = time.perf_counter()
            run_scenario(sc, Path(tmp) / "one_block.h5", quiet=True)
            wall = time.perf_counter() - t0
        return {"us_per_step": 1e6 * wall / STEPS, "rebuilds_per_1000": float("nan")}
    from dembox.engine.simulation import Simulation
    from dembox.model import build_model
    sim = Simulation(build_model(parse_scenario(tomli_w.dumps(doc), source=f"<{case}>")))
    sim.initialise()
    sim.advance(200)                          # compile (or load) the kernels
    r0 = sim.rebuilds
    t0 = time.perf_counter()
    sim.advance(STEPS)
    wall = time.perf_counter() - t0
    return {"us_per_step": 1e6 * wall / STEPS, "rebuilds_per_1000": 1000.0 * (sim.rebuilds - r0) / STEPS}


def _one(case: str, checkout: Path | None) -> dict:
    """measure(case) in a fresh process, with the dembox of `checkout` (None: this one)."""
    root = checkout if checkout is not None else Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=str(root), NUMBA_NUM_THREADS="1")
    code = ("import json, sys; sys.path.insert(0, %r); import bench_one_block as b; "
            "print(json.dumps(b.measure(%r)))" % (str(Path(__file__).resolve().parent), case))
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=str(root), capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"{case} ({root}): {out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=CASES)
    ap.add_argument("--compare", type=Path, default=None, help="another checkout, run alternately")
    args = ap.parse_args(argv)
    engines = [None] + ([args.compare.resolve()] if args.compare else [])
    for case in args.cases:
        runs = {e: [] for e in engines}
        for _ in range(args.repeat):
            for e in engines:                       # alternate: the same noise for both
                runs[e].append(_one(case, e))
        line = f"{case:12s}"
        med = {}
        for e in engines:
            us = statistics.median(r["us_per_step"] for r in runs[e])
            rb = statistics.median(r["rebuilds_per_1000"] for r in runs[e])
            med[e] = us
            name = "this" if e is None else "other"
            line += f"  {name}: {us:8.2f} us/step {1e6 / us:9.0f} steps/s {rb:6.1f} rebuilds/1000"
        if args.compare:
            line += f"  other/this {med[engines[1]] / med[None]:.2f}"
        print(line, flush=True)


if __name__ == "__main__":
    main()
