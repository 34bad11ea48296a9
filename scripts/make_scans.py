#!/usr/bin/env python
"""Write the example "scans" of scenarios/scans/: five synthetic scanned blocks, binary STL
in millimetres, as a photogrammetry or laser scan of small rock fragments would give them
(a closed triangulated surface of about 640 vertices, with bumps and small hollows: not
quite convex).  They stand in for real scans in scenarios/small_scans.toml (a shape whose
file is "scans/*.stl"); the files are committed, this script says how they were made.

    python scripts/make_scans.py [--out scenarios/scans]
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import trimesh

#: outer extents (mm) of the five fragments, about the paper's brick's volume
EXTENTS = ((29.0, 19.0, 13.0), (24.0, 21.0, 11.0), (22.0, 19.0, 17.0), (32.0, 15.0, 12.0), (26.0, 20.0, 14.0))


def scan(extents, seed: int) -> trimesh.Trimesh:
    """An ellipsoid of the given extents (mm) with random low-order bumps (+-8 % of the
    radius) and fine roughness (+-1.5 %), on a subdivided icosahedron (642 vertices)."""
    rng = np.random.default_rng(seed)
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    u = np.asarray(sphere.vertices, float)
    bumps = np.zeros(len(u))
    for _ in range(6):                                  # a few broad bumps and dents
        c = rng.normal(size=3)
        c /= np.linalg.norm(c)
        bumps += rng.uniform(-0.08, 0.08) * np.exp(-((1.0 - u @ c) / 0.15))
    rough = rng.uniform(-0.015, 0.015, len(u))
    r = 1.0 + bumps + rough
    v = u * r[:, None] * (np.asarray(extents, float) / 2.0)
    return trimesh.Trimesh(vertices=v, faces=np.asarray(sphere.faces), process=False)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(Path(__file__).resolve().parents[1] / "scenarios" / "scans"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for k, ext in enumerate(EXTENTS):
        m = scan(ext, seed=100 + k)
        path = out / f"fragment_{k + 1}.stl"
        path.write_bytes(trimesh.exchange.stl.export_stl(m))
        print(f"{path}: {len(m.vertices)} vertices, {len(m.faces)} triangles, watertight {m.is_watertight}, "
              f"volume {m.volume:.0f} mm3, hull +{100 * (m.convex_hull.volume / m.volume - 1):.1f} %")


if __name__ == "__main__":
    main()
