#!/usr/bin/env python
"""Cost of a terrain surface: the same brick flow on rectangles and on a raster of triangles.

    python scripts/bench_terrain.py --bricks 1000 --triangles 1000000 --threads 2 --repeat 5

The scene of scripts/bench.py (the paper's bricks flowing down a 45 degree slope onto a
horizontal run-out) twice: on its two rectangles, and on one ESRI ASCII elevation raster
of the same two planes (written to a temporary folder, read through `type = "grid"`),
widened across the flow until it holds about --triangles triangles (the bricks only meet
the middle of it; cells of --cell m, 3 cm by default: the size of a brick, as a real
terrain's cells are the size of its blocks).  The rectangles are as wide as the raster.
Both runs start from the same lattice and are warmed up alike; then windows of each are
timed in alternation (old, new, old, new: the host's noise falls on both) and we print the
medians of microseconds per body-step, their ratio, the contacts per body, the model
build time of the terrain, the bytes of the geometry arrays per triangle and the peak
resident memory.
"""
from __future__ import annotations

import argparse
import math
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import tomli_w

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench import slope_scenario  # noqa: E402

from dembox.scenario import load_scenario, parse_scenario  # noqa: E402


def raster_doc(n: int, triangles: int, cell: float, folder: Path) -> tuple[dict, dict, int]:
    """(the rectangles' scenario, the raster's scenario, its triangle count)."""
    from dembox.terrain.raster_io import write_raster
    from dembox.terrain.surface import GridGeoref
    s = math.sqrt(0.5)
    x_lo, x_hi = -3 * s, 3.0
    m = int(math.ceil(-x_lo / cell))                  # samples at x = -m cell ... 0 ... so the bend is a row
    ncols = m + int(math.floor(x_hi / cell)) + 1
    nrows = max(2, int(round(triangles / (2 * (ncols - 1)))) + 1)
    west = -m * cell - 0.5 * cell
    width = nrows * cell
    g = GridGeoref(nrows=nrows, ncols=ncols, west=west, north=0.5 * width, dx=cell, dy=cell, nodata=-9999.0)
    e, _ = g.cell_centres()
    z = np.tile(np.maximum(0.0, -e), (nrows, 1))      # the 45 degree slope for x < 0, flat beyond
    write_raster(folder / "slope.asc", z, g)
    rect = slope_scenario(n)
    zc = (nrows - 1) * cell                             # the sample rows span z in [-zc/2, zc/2]
    xs0, xs1 = float(e[0]), float(e[-1])
    rect["supports"] = [
        {"name": "slope", "type": "rectangle", "material": "forex", "origin": [xs0, -xs0, -zc / 2],
         "u": [-xs0, xs0, 0.0], "v": [0.0, 0.0, zc], "radius": 0.001},
        {"name": "runout", "type": "rectangle", "material": "forex", "origin": [0.0, 0.0, -zc / 2],
         "u": [xs1, 0.0, 0.0], "v": [0.0, 0.0, zc], "radius": 0.001}]
    grid = dict(rect)
    grid["supports"] = [{"name": "ground", "type": "grid", "file": "slope.asc", "material": "forex",
                         "radius": 0.001}]
    return rect, grid, 2 * (nrows - 1) * (ncols - 1)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bricks", type=int, default=1000)
    ap.add_argument("--triangles", type=int, default=1_000_000)
    ap.add_argument("--cell", type=float, default=0.03, help="raster cell (m)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--warmup", type=float, default=0.1, help="s of simulated time before measuring")
    ap.add_argument("--window", type=float, default=0.01, help="s of simulated time per window")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)
    import numba

    from dembox.engine.simulation import Simulation
    from dembox.model import build_model
    numba.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        rect_doc, grid_doc, ntri = raster_doc(args.bricks, args.triangles, args.cell, folder)
        (folder / "grid.toml").write_text(tomli_w.dumps(grid_doc))
        rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        t0 = time.perf_counter()
        grid_model = build_model(load_scenario(folder / "grid.toml"))
        build = time.perf_counter() - t0
        rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    rect_model = build_model(parse_scenario(tomli_w.dumps(rect_doc), source="<bench>"))
    geo = grid_model.geometry
    ref = rect_model.geometry
    nbytes = sum(getattr(geo, f).nbytes for f in geo._fields if hasattr(getattr(geo, f), "nbytes"))
    nbytes_ref = sum(getattr(ref, f).nbytes for f in ref._fields if hasattr(getattr(ref, f), "nbytes"))
    sims = {}
    for name, model in (("rectangles", rect_model), ("terrain", grid_model)):
        sim = Simulation(model)
        sim.initialise()
        sim.advance(int(round(args.warmup / sim.dt)))
        sims[name] = sim
    steps = max(1, int(round(args.window / sims["terrain"].dt)))
    times = {k: [] for k in sims}
    for _ in range(args.repeat):
        for name, sim in sims.items():
            t0 = time.perf_counter()
            sim.advance(steps)
            times[name].append(1e6 * (time.perf_counter() - t0) / (steps * args.bricks))
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"{args.bricks} bricks, {args.threads} threads, windows of {steps} steps x {args.repeat}, "
          f"terrain of {ntri} triangles ({args.cell} m cells)")
    for name, sim in sims.items():
        print(f"  {name:10s}: {med[name]:.3f} us/body-step (windows {', '.join(f'{x:.3f}' for x in times[name])}), "
              f"contacts/body {sim.n_contacts / args.bricks:.2f}, t = {sim.time:.3f} s")
    print(f"  ratio terrain / rectangles: {med['terrain'] / med['rectangles']:.3f}")
    print(f"  terrain model: built in {build:.1f} s; geometry arrays {(nbytes - nbytes_ref) / ntri:.0f} bytes "
          f"per triangle ({(nbytes - nbytes_ref) / 2**20:.0f} MiB); peak RSS {rss1:.0f} MiB "
          f"(+{rss1 - rss0:.0f} MiB while building)")


if __name__ == "__main__":
    main()
