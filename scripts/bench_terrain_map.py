#!/usr/bin/env python
"""Cost of the terrain analysis: N bricks on a raster terrain, `dembox analyse` of the run.

    python scripts/bench_terrain_map.py --bricks 1000 5000 --side 4 8 --cell 0.01

A rough DEM (a 20 degree slope with bumps of 5 cm) of `--cell` m cells, side 1.25 x the
largest `--side`; N bricks (31 x 15 x 8 mm) scattered flat over a square of `--side` m at
the ground, released 0.5 m up the slope.  A run file is written through the store (no
simulation), then analysed (the deposit's cells on the frame grid of the same cell and the
thickness map on the raster's grid, 3 x 3 sample lines a cell).  Prints, per case: the
triangles, the map window's cells, the seconds of the thickness map alone
(dembox.analysis.terrain.thickness_map: the bodies' columns and the ground at every sample)
and of the whole analysis (series off), the median of --repeat.
"""
from __future__ import annotations

import argparse
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bricks", type=int, nargs="+", default=[1000, 5000])
    ap.add_argument("--side", type=float, nargs="+", default=[4.0, 8.0])
    ap.add_argument("--cell", type=float, default=0.01)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    from scipy.spatial.transform import Rotation

    from conftest import scenario
    from dembox.analysis.analyse import analyse_run
    from dembox.model import build_model
    from dembox.terrain import GridGeoref
    from terrain_analysis_helpers import T_LEN, brick_doc, flat_quat, grid_terrain, to_wxyz, write_terrain_run

    side_max = max(args.side)
    n = int(math.ceil(1.25 * side_max / args.cell))
    origin = (500000.0, 800.0, 4000000.0)
    g = GridGeoref(nrows=n, ncols=n, west=origin[0] - 0.125 * side_max, north=origin[2] + 0.125 * side_max,
                   dx=args.cell, dy=args.cell, nodata=-9999.0, origin=origin, fmt="tif")
    x, z = g.world_xz()
    X, Z = np.meshgrid(x, z)
    Y = -math.tan(math.radians(20.0)) * X + 0.05 * np.sin(3.0 * X) * np.cos(2.0 * Z)
    terrain = grid_terrain(g, Y + origin[1])
    rng = np.random.default_rng(7)
    print(f"DEM {n} x {n} cells of {args.cell} m, {terrain.n_triangles} triangles")
    print(f"{'bricks':>7} {'side m':>7} {'window cells':>13} {'map s':>7} {'analyse s':>10}")
    with tempfile.TemporaryDirectory() as tmp:
        for nb in args.bricks:
            for side in args.side:
                doc = brick_doc(nb, analysis={"cell": args.cell})
                model = build_model(scenario(doc), allow_unstable_dt=True)
                px = rng.uniform(0.0, side, nb)
                pz = rng.uniform(0.0, side, nb)
                py = (-math.tan(math.radians(20.0)) * px + 0.05 * np.sin(3.0 * px) * np.cos(2.0 * pz)
                      + T_LEN / 2)
                P = np.stack([px, py, pz], axis=1)
                turn = Rotation.from_euler("y", rng.uniform(0, 360, (nb, 1)), degrees=True)
                Q = to_wxyz(turn * flat_quat(model))
                path = Path(tmp) / f"b{nb}_{side}.h5"
                write_terrain_run(path, doc, [terrain], [(0.0, P + [-0.5, 0.18, 0.0], Q), (1.0, P, Q)])
                times, maps = [], []
                for _ in range(args.repeat):
                    t0 = time.perf_counter()
                    a = analyse_run(path, series=False)
                    times.append(time.perf_counter() - t0)
                    maps.append(a.deposit["terrain"]["map"].seconds)
                tm = a.deposit["terrain"]["map"]
                r0, r1, c0, c1 = tm.window
                print(f"{nb:>7} {side:>7.3g} {(r1 - r0) * (c1 - c0):>13} {statistics.median(maps):>7.2f} "
                      f"{statistics.median(times):>10.2f}")


if __name__ == "__main__":
    main()
