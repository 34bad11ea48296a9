"""Where the kernels' compile time goes: run a scenario (or a step count of it) with an
empty or warm kernel cache and list, per compiled function, the time Numba spent on it.

    XDG_CACHE_HOME=$(mktemp -d) python scripts/compile_profile.py scenarios/brick_drop.toml
    XDG_CACHE_HOME=$(mktemp -d) python scripts/compile_profile.py scenarios/small_random.toml --steps 2000

For each function compiled (or loaded from the cache) it prints the inclusive time
(itself and the functions it compiled on the way) and the exclusive time (the inclusive
time less that of the nested compiles), with whether it is a parallel variant, sorted by
exclusive time; then the total and the wall time of the whole run. Numba's event API
(numba.core.event, "numba:compile") gives the times.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", type=Path)
    ap.add_argument("--top", type=int, default=30, help="rows to print (default 30)")
    ap.add_argument("--steps", type=int, default=None, help="stop the run after this many steps")
    args = ap.parse_args(argv)

    t_start = time.perf_counter()
    from numba.core import event

    stack = []           # [name, start, child time]
    rows = {}            # name -> [inclusive, exclusive, count, parallel]

    class Listener(event.Listener):
        def on_start(self, ev):
            stack.append([_name(ev), time.perf_counter(), 0.0])

        def on_end(self, ev):
            name, t0, child = stack.pop()
            dt = time.perf_counter() - t0
            if stack:
                stack[-1][2] += dt
            row = rows.setdefault(name, [0.0, 0.0, 0, _parallel(ev)])
            row[0] += dt
            row[1] += dt - child
            row[2] += 1

    event.register("numba:compile", Listener())

    from dembox.run import run_scenario
    from dembox.scenario import load_scenario
    scenario = load_scenario(args.scenario)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run.h5"
        t_run = time.perf_counter()
        run_scenario(scenario, out, quiet=True, stop_after_steps=args.steps, reuse_packings=False)
        t_end = time.perf_counter()

    total = sum(r[1] for r in rows.values())
    print(f"{'function':60s} {'incl s':>8s} {'excl s':>8s} {'n':>3s} par")
    for name, (inc, exc, n, par) in sorted(rows.items(), key=lambda kv: -kv[1][1])[: args.top]:
        print(f"{name:60s} {inc:8.2f} {exc:8.2f} {n:3d} {'P' if par else ''}")
    print(f"\n{len(rows)} functions, compile (exclusive sum) {total:.1f} s; run {t_end - t_run:.1f} s; "
          f"wall since start {t_end - t_start:.1f} s; cache {os.environ.get('NUMBA_CACHE_DIR')}")
    return 0


def _name(ev) -> str:
    d = ev.data.get("dispatcher")
    f = getattr(d, "py_func", None)
    if f is None:
        return str(d)
    return f"{f.__module__.replace('dembox.', '')}.{f.__qualname__}"


def _parallel(ev) -> bool:
    d = ev.data.get("dispatcher")
    opts = getattr(d, "targetoptions", {}) or {}
    return bool(opts.get("parallel"))


if __name__ == "__main__":
    sys.exit(main())
