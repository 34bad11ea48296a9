#!/usr/bin/env python
"""A small synthetic valley on real-world map coordinates, and a rock avalanche scenario on it.

    python scripts/make_valley.py                     # writes scenarios/terrain/ (the shipped files)
    python scripts/make_valley.py --out-dir /tmp/v --blocks 60

The terrain (docs/terrain.md, "The valley example"): a gully cut some 20 m deep into a 35 degree
mountainside, about a hundred metres across rim to rim, its floor at 35 degrees over most of its
length (easing to about 15 degrees at its mouth), running south and curving to the south-east
near its mouth, where it opens onto a debris fan (a cone of 18 degrees at its apex easing to 5
degrees, about 100 m in radius) on a valley floor that drains east at 3 degrees, rises gently to
the mountain and at 20 degrees to the far valley side.  Map frame: UTM-like easting E and
northing N (m, around 612000 / 5102000; no CRS is declared: the valley is made up), elevation Z
(m, 1211-1417).  The fan apex (the gully's mouth) is at E = 612100, N = 5101950, Z = 1250; the
scenario's `origin` puts the world origin there.

Files written (all deterministic: a rerun writes the same bytes):

* valley.asc            elevation, ESRI ASCII grid, 4 m cells (125 x 110), centimetre values
* valley.tif            the same values as a GeoTIFF (float64, via dembox.terrain.write_raster)
* valley_materials.asc  material codes on the same grid: 1 rock (gully and mountainside),
                        2 scree (the fan), 3 forest floor (the valley floor)
* valley.toml           the scenario: --blocks rock blocks (4 boxes, 0.6 to 1.8 m, and 2 irregular
                        polyhedra, a skewed parallelepiped and a wedge of about 1.2 m; 2700 kg/m3)
                        released in the upper gully, 150-180 m above its mouth

Blocks are placed on a lattice that follows the gully floor (rows along the curved centreline,
two layers), every block's bounding sphere clear of the ground (the exact triangulated surface
dembox builds from the grid) and of its neighbours, with a uniformly random orientation drawn
from --seed.  numpy only (plus dembox.terrain.write_raster for the GeoTIFF, skipped by --no-tif).
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

# ----------------------------------------------------------------------------- the map
E_APEX, N_APEX, Z_APEX = 612100.0, 5101950.0, 1250.0   # fan apex = gully mouth (m)
CELL = 4.0                                             # m
NCOLS, NROWS = 125, 110                                # 500 m x 440 m
WEST, SOUTH = 611850.0, 5101750.0                      # outer corner of the lower-left cell
NORTH = SOUTH + NROWS * CELL
GULLY_SLOPE = math.radians(35.0)   # along the gully floor (and the mountainside)
BEND_A, BEND_L = 60.0, 120.0       # centreline E_c = E_apex - A (1 - exp(-t / L)), t = N - N_apex
GULLY_DEPTH, GULLY_HALF = 25.0, 35.0   # incision depth (m), Gaussian half-width b (m)
DEPTH_FADE = 60.0                  # the incision deepens over this distance above the foot (m)
FAN_S0, FAN_SINF, FAN_RHO = math.tan(math.radians(18.0)), math.tan(math.radians(5.0)), 80.0
FLOOR_DROP = 22.0                  # valley floor below the apex (m), under the apex
FLOOR_EAST = math.tan(math.radians(3.0))   # the floor drains east
FLOOR_NORTH = math.tan(math.radians(1.5))  # and rises to the mountain
FAR_SIDE_N, FAR_SIDE = N_APEX - 150.0, math.tan(math.radians(20.0))  # the far valley side
SMOOTH = 2.0                       # m, soft maximum between mountain, fan and floor
FAN_MIN = 0.5                      # m of fan above the floor: scree (code 2), else forest (3)
ROCK, SCREE, FOREST = 1, 2, 3


def centreline(t):
    """Easting of the gully's centreline at t = N - N_apex, and its derivative dE/dN."""
    t = np.asarray(t, float)
    up = t >= 0
    e = np.where(up, E_APEX - BEND_A * (1.0 - np.exp(-np.maximum(t, 0.0) / BEND_L)),
                 E_APEX - BEND_A * t / BEND_L)
    de = np.where(up, -BEND_A / BEND_L * np.exp(-np.maximum(t, 0.0) / BEND_L), -BEND_A / BEND_L)
    return e, de


def arc_length(t):
    """Length of the centreline (m, in plan) from the apex to t >= 0 (trapezoids on 0.05 m)."""
    tt = np.arange(0.0, NROWS * CELL + 100.0, 0.05)
    _, de = centreline(tt)
    ds = np.sqrt(1.0 + de * de)
    s = np.concatenate([[0.0], np.cumsum(0.5 * (ds[1:] + ds[:-1]) * np.diff(tt))])
    return np.interp(np.maximum(t, 0.0), tt, s)


def surfaces(E, N):
    """(mountain, fan, floor) elevations (m) at map points (E, N)."""
    t = N - N_APEX
    ec, _ = centreline(t)
    d = E - ec
    tg = np.maximum(t, 0.0)
    # the mountainside: a 35 degree face whose foot runs east-west through the fan apex; the gully
    # is cut into it, a Gaussian trough of depth D(t) (0 at the foot, GULLY_DEPTH up the face)
    # whose floor climbs at 35 degrees along the curved centreline (the arc length s(t) >= t) and
    # eases towards its mouth as the depth fades in
    depth = GULLY_DEPTH * (1.0 - np.exp(-tg / DEPTH_FADE))
    face = Z_APEX + math.tan(GULLY_SLOPE) * t
    floor_line = np.where(t >= 0, Z_APEX + math.tan(GULLY_SLOPE) * arc_length(t) - depth, face)
    rim = np.maximum(face, floor_line)
    mountain = rim - (rim - floor_line) * np.exp(-(d / GULLY_HALF) ** 2)
    r = np.hypot(E - E_APEX, N - N_APEX)
    fan = Z_APEX - FAN_SINF * r - (FAN_S0 - FAN_SINF) * FAN_RHO * (1.0 - np.exp(-r / FAN_RHO))
    floor = (Z_APEX - FLOOR_DROP - FLOOR_EAST * (E - E_APEX) + FLOOR_NORTH * (N - N_APEX)
             + FAR_SIDE * np.maximum(FAR_SIDE_N - N, 0.0))
    return mountain, fan, floor


def soft_max(a, b, k=SMOOTH):
    m = np.maximum(a, b)
    return m + k * np.log(np.exp((a - m) / k) + np.exp((b - m) / k))


def elevation_and_codes():
    """(Z (nrows, ncols) m, rounded to the cm as written, codes (nrows, ncols)), row 0 north."""
    e = WEST + (np.arange(NCOLS) + 0.5) * CELL
    n = NORTH - (np.arange(NROWS) + 0.5) * CELL
    E, N = np.meshgrid(e, n)
    mountain, fan, floor = surfaces(E, N)
    z = soft_max(soft_max(mountain, fan), floor)
    # the values exactly as the .asc holds them (parsed back), so that the GeoTIFF copy and the
    # placement below see the very surface dembox reads
    z = np.array([float(f"{v:.2f}") for v in z.ravel()]).reshape(z.shape)
    codes = np.full(z.shape, FOREST, np.int64)
    codes[(fan >= mountain) & (fan - floor > FAN_MIN)] = SCREE
    codes[(mountain > fan) & (mountain > floor)] = ROCK
    return z, codes


def write_asc(path: Path, values, fmt: str, nodata: str) -> None:
    head = [f"ncols {NCOLS}", f"nrows {NROWS}", f"xllcorner {WEST:.1f}", f"yllcorner {SOUTH:.1f}",
            f"cellsize {CELL:.1f}", f"NODATA_value {nodata}"]
    lines = [" ".join(fmt.format(v) for v in row) for row in values]
    path.write_text("\n".join(head + lines) + "\n", encoding="ascii", newline="\n")


def ground(z, E, N):
    """Elevation (m) of dembox's triangulated surface of the grid z at map points (E, N): two
    triangles per quad of samples, cut along the north-west - south-east diagonal
    (docs/scenario.md, "Raster triangulation")."""
    f = (np.asarray(E, float) - WEST) / CELL - 0.5          # column coordinate of the samples
    g = (NORTH - np.asarray(N, float)) / CELL - 0.5         # row coordinate (south positive)
    c = np.clip(np.floor(f).astype(np.int64), 0, NCOLS - 2)
    r = np.clip(np.floor(g).astype(np.int64), 0, NROWS - 2)
    u, w = f - c, g - r                                     # east, south fractions in the quad
    nw, sw, se, ne = z[r, c], z[r + 1, c], z[r + 1, c + 1], z[r, c + 1]
    lower = nw + w * (sw - nw) + u * (se - sw)              # T0: the south-west half (w >= u)
    upper = nw + u * (ne - nw) + w * (se - ne)              # T1: the north-east half
    return np.where(w >= u, lower, upper)


def disk_max(z, E, N, R):
    """Highest ground within horizontal distance R of (E, N): the surface is linear on each
    triangle, so its maximum over the disk is at a sample inside it or on its rim (sampled
    every 2 degrees; the chord error is covered by the placement margin)."""
    a = np.linspace(0.0, 2.0 * math.pi, 180, endpoint=False)
    rim = ground(z, E + R * np.cos(a), N + R * np.sin(a)).max()
    f = (E - WEST) / CELL - 0.5
    g = (NORTH - N) / CELL - 0.5
    c0, c1 = max(0, math.floor(f - R / CELL)), min(NCOLS - 1, math.ceil(f + R / CELL))
    r0, r1 = max(0, math.floor(g - R / CELL)), min(NROWS - 1, math.ceil(g + R / CELL))
    cc, rr = np.meshgrid(np.arange(c0, c1 + 1), np.arange(r0, r1 + 1))
    inside = np.hypot(WEST + (cc + 0.5) * CELL - E, NORTH - (rr + 0.5) * CELL - N) <= R
    return max(float(rim), float(z[rr[inside], cc[inside]].max()) if inside.any() else -math.inf)


# ----------------------------------------------------------------------------- the blocks
# outer sizes (rounding included) and sweeping radii, m; share of the blocks
BOXES = {
    "cobble": ((0.6, 0.5, 0.45), 0.05, 0.25),
    "block": ((1.2, 0.9, 0.7), 0.06, 0.20),
    "slab": ((1.5, 1.1, 0.45), 0.06, 0.10),
    "boulder": ((1.8, 1.2, 1.0), 0.08, 0.05),
}
# Irregular blocks: the shapes jointed rock breaks into, a skewed parallelepiped (three joint sets
# at 65-90 degrees to each other) and a wedge (a skewed triangular prism), core edge lengths (m).
# Every two faces of a block are more than MIN_FACE_ANGLE apart: see docs/terrain.md, "Known
# limitations" (the engine mishandles the opening of a vertex contact on a polyhedron whose faces
# are closer than 60 degrees, e.g. an icosahedral rock).
ROCKS = {
    "rhomb": ("parallelepiped", (1.1, 0.8, 0.55), 0.06, 0.25),
    "wedge": ("wedge", (1.2, 0.9, 0.6), 0.06, 0.15),
}
MIN_FACE_ANGLE = 65.0  # degrees
SKEW = 20.0            # degrees: the largest tilt of a joint (or of a wedge's axis) off a right angle
DENSITY = 2700.0       # kg/m3
GAP = 0.15             # m, clearance between bounding spheres, and to the ground, as placed
RELEASE_T = 150.0      # m: the release lattice starts this far up the centreline (northing from the mouth)
ACROSS = 12            # sites across the gully per row
LAYERS = 2


def _tilted(rng, axis, deg):
    """The unit vector `axis` tilted by a random angle up to `deg` in a random direction."""
    axis = np.asarray(axis, float)
    other = np.cross(axis, [0.3, 0.5, 0.8])
    other /= np.linalg.norm(other)
    third = np.cross(axis, other)
    phi = rng.uniform(0.0, 2.0 * math.pi)
    th = math.radians(deg) * math.sqrt(rng.uniform(0.0, 1.0))
    return math.cos(th) * axis + math.sin(th) * (math.cos(phi) * other + math.sin(phi) * third)


def _face_normals(v):
    """Outward unit normals of the convex hull's planar faces of the few points v (brute force)."""
    c = v.mean(axis=0)
    out = []
    n = len(v)
    for i in range(n):
        for j in range(i + 1, n):
            for k in range(j + 1, n):
                m = np.cross(v[j] - v[i], v[k] - v[i])
                if np.linalg.norm(m) < 1e-9:
                    continue
                m /= np.linalg.norm(m)
                side = (v - v[i]) @ m
                if np.all(side <= 1e-9) or np.all(side >= -1e-9):
                    m = m if (c - v[i]) @ m < 0 else -m
                    if not any(np.allclose(m, o, atol=1e-6) for o in out):
                        out.append(m)
    return np.array(out)


def irregular_rock(rng, kind, lengths):
    """Core vertices (m, exact to the mm, so that the faces are exactly planar as written) of a
    skewed parallelepiped or wedge whose faces are pairwise more than MIN_FACE_ANGLE apart."""
    L = np.asarray(lengths, float)
    for _ in range(1000):
        e = [np.round(L[k] * _tilted(rng, np.eye(3)[k], SKEW), 3) for k in range(3)]
        if kind == "parallelepiped":
            v = np.array([a * e[0] + b * e[1] + c * e[2] for a in (0, 1) for b in (0, 1) for c in (0, 1)])
        else:
            # a triangle in the plane of e0, e1 (angles of 40-80 degrees at its base), swept along e2
            t = math.radians(rng.uniform(40.0, 80.0))
            apex = np.round(0.5 * e[0] + (L[1] * math.sin(t)) * (e[1] / np.linalg.norm(e[1])), 3)
            tri = np.array([np.zeros(3), e[0], apex])
            v = np.concatenate([tri, tri + e[2]])
        v = np.round(v, 3) + 0.0
        n = _face_normals(v)
        cos = n @ n.T - 2.0 * np.eye(len(n))
        if np.all(cos < math.cos(math.radians(MIN_FACE_ANGLE))):
            return v
    raise RuntimeError("no rock drawn")


def random_quaternion(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    if q[0] < 0:
        q = -q
    return q


def fmt(x, nd):
    s = f"{x:.{nd}f}"
    return "0." + "0" * nd if s in ("-0." + "0" * nd,) else s


def vec(v, nd):
    return "[" + ", ".join(fmt(x, nd) for x in v) + "]"


# ----------------------------------------------------------------------------- scenario text
HEADER = '''\
format = 1
title = "Rock avalanche down a 35 degree gully onto its fan: {n} blocks on a synthetic valley (4 m raster)"
# Generated by scripts/make_valley.py (do not edit: rerun it; docs/terrain.md, "The valley example").
# Terrain: valley.asc (elevation, ESRI ASCII grid, 4 m cells, UTM-like map coordinates) with
# valley_materials.asc (codes 1 rock, 2 scree, 3 forest floor); the world origin is the fan apex
# (the gully's mouth) E = 612100, N = 5101950, Z = 1250: x = E - 612100 (east), y = Z - 1250 (up),
# z = -(N - 5101950) (south).  The blocks start at rest in two layers on the upper gully floor,
# {t0:.0f}-{t1:.0f} m (northing) above the mouth, and run until they rest on the fan.

[simulation]
dt = "auto"                  # dt_safety x the critical step of the cobble/cobble contact
dt_safety = 0.5              # 2.2e-4 s: twice the default, as scenarios/small_random.toml (docs/accuracy.md:
                             # a single avalanche's deposit is limited by its chaos, not by dt, up to 0.5)
gravity = [0.0, -9.81, 0.0]  # m/s2
seed = {seed}                    # (nothing random in the run itself: the blocks' orientations come from the generator)
skin = 0.1                   # m, Verlet-list skin (blocks travel at up to ~20 m/s)

[output]
file = "valley.h5"
snapshot_every = 0.1         # s (rest is checked at snapshots)
checkpoint_every = 5.0       # s of simulated time

# Contact laws (dembox's bilinear normal law, incremental Coulomb friction; docs/physics.md).
# ILLUSTRATIVE values, not calibrated on any site: en2 (the square of the normal restitution) and
# mu in the ranges used in rockfall practice (normal restitution about 0.5 on bedrock, about 0.3 on
# talus and on soil with vegetation; friction angles of 30-35 degrees), kt/kn as the paper's Table 1.
# kn is scaled to the blocks' mass and speeds, not to the rock's modulus: a normal contact lasts
# pi sqrt(m/kn) = 6 ms for a 356 kg cobble, 14 ms for a 2 t block (dt = "auto" 2.2e-4 s); a 5.8 t
# boulder at rest on 4 corners presses 0.14 mm into the ground, and a 1.7 t block tumbling onto a
# corner at 15-20 m/s (effective mass about a third of its own) 4-5 cm, within the 5-8 cm + 5 cm of
# its own and the ground's rounding (the cores must not meet: with kn = 3e7 one did, at t = 14.6 s).
[materials.rock]
density = {density:.1f}             # kg/m3: the blocks, and the bedrock of the gully (code 1)
[materials.scree]
density = 2000.0             # kg/m3 (a fixed support's density is not used)
[materials.forest]
density = 1500.0             # kg/m3 (not used)

[[interactions]]             # block/block and block/bedrock
pair = ["rock", "rock"]
kn = 1.0e8                   # N/m
en2 = 0.25                   # normal restitution 0.5
kt_kn = 0.3
mu = 0.55                    # 29 degrees

[[interactions]]             # block/scree (the fan): a loose granular cover
pair = ["rock", "scree"]
kn = 8.0e7
en2 = 0.1                    # normal restitution 0.32
kt_kn = 0.3
mu = 0.6                     # 31 degrees

[[interactions]]             # block/forest floor (soil, roots, litter)
pair = ["forest", "rock"]
kn = 6.0e7
en2 = 0.08                   # normal restitution 0.28
kt_kn = 0.3
mu = 0.7                     # 35 degrees

# ---------------------------------------------------------------- block shapes (outer sizes, m)
'''

FOOTER = '''
# ---------------------------------------------------------------- terrain
[[supports]]
name = "valley"
type = "grid"
file = "valley.asc"          # relative to this file
material = "rock"            # cells without a code (none here)
radius = 0.05                # m, the rounding of every triangle
origin = [{e:.1f}, {z:.1f}, {n:.1f}]   # map point [E, Z, N] at the world origin: the fan apex
material_file = "valley_materials.asc"
materials = {{ "1" = "rock", "2" = "scree", "3" = "forest" }}

# ---------------------------------------------------------------- the run
[[stages]]
name = "avalanche"
until = "rest"
max_duration = 60.0          # s
rest_kinetic_energy = {rest_ke:.1f}   # J in all ({rest_per:.1f} J a block: a 2 t block at 2 cm/s)
rest_time = 0.5              # s

[analysis]
origin = [0.0, 0.0, 0.0]     # the fan apex
downstream = {down}   # the gully's direction at its mouth (south-east)
up = [0.0, 1.0, 0.0]
release_point = {rel}   # the upstream end of the released mass, on the gully floor (phi_app's apex)
cell = 0.5                   # m
'''


def build(out: Path, nblocks: int, seed: int, tif: bool) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    z, codes = elevation_and_codes()
    write_asc(out / "valley.asc", z, "{:.2f}", "-9999")
    write_asc(out / "valley_materials.asc", codes, "{:d}", "-9999")
    if tif:
        sys.path.insert(0, str(ROOT))
        from dembox.terrain import GridGeoref, write_raster
        g = GridGeoref(nrows=NROWS, ncols=NCOLS, west=WEST, north=NORTH, dx=CELL, dy=CELL, nodata=-9999.0)
        write_raster(out / "valley.tif", z, g)

    rng = np.random.default_rng(seed)
    # ---- shapes
    shape_text, reach, mass, share = [], {}, {}, {}
    for name, (size, r, frac) in BOXES.items():
        shape_text.append(f'[shapes.{name}]\ntype = "box"\nsize = {vec(size, 2)}\nradius = {r:.2f}\n')
        reach[name] = 0.5 * math.sqrt(sum(s * s for s in size))
        core = [s - 2 * r for s in size]
        vol = (core[0] * core[1] * core[2] + 2 * r * (core[0] * core[1] + core[1] * core[2] + core[0] * core[2])
               + math.pi * r * r * sum(core) + 4.0 / 3.0 * math.pi * r ** 3)
        mass[name], share[name] = DENSITY * vol, frac
    for name, (kind, lengths, r, frac) in ROCKS.items():
        v = irregular_rock(rng, kind, lengths)
        # the core's centroid is the mean of the vertices for both kinds (a parallelepiped, a prism);
        # bounding sphere about the centre of mass: the swept centroid is within r of the core's
        c = v.mean(axis=0)
        reach[name] = float(np.max(np.linalg.norm(v - c, axis=1))) + 2 * r
        vol = abs(np.linalg.det(np.array([v[4] - v[0], v[2] - v[0], v[1] - v[0]]))) if kind == "parallelepiped" \
            else 0.5 * abs(np.dot(np.cross(v[1] - v[0], v[2] - v[0]), v[3] - v[0]))
        mass[name], share[name] = DENSITY * vol, frac   # (the core's mass: for the listing only)
        vt = ",\n    ".join(vec(p, 3) for p in v)
        shape_text.append(f'[shapes.{name}]\ntype = "polyhedron"   # a {kind}: core vertices (m), faces from '
                          f'their convex hull\nradius = {r:.2f}\nvertices = [\n    {vt},\n]\n')
    # ---- which shape each block has: the shares, rounded, in a shuffled order
    names = list(share)
    total = sum(share.values())
    counts = [int(math.floor(share[k] / total * nblocks)) for k in names]
    for k in np.argsort([-(share[k] / total * nblocks - c) for k, c in zip(names, counts)], kind="stable"):
        if sum(counts) >= nblocks:
            break
        counts[k] += 1
    kinds = np.repeat(np.arange(len(names)), counts)
    rng.shuffle(kinds)
    # ---- sites: rows along the curved centreline, ACROSS sites a row, LAYERS layers
    rmax = max(reach.values())
    pitch = 2.0 * rmax + GAP
    per_layer = math.ceil(nblocks / LAYERS)
    rows = math.ceil(per_layer / ACROSS)
    blocks = []
    t_top = RELEASE_T + (rows - 1) * pitch
    below = {}   # (row, site) -> (centre height, bounding radius) of the block under it
    for layer in range(LAYERS):
        for i in range(rows):
            t = RELEASE_T + i * pitch
            ec, _ = centreline(t)
            for j in range(ACROSS):
                if len(blocks) >= nblocks:
                    break
                k = int(kinds[len(blocks)])
                R = reach[names[k]]
                E = float(ec) + (j - (ACROSS - 1) / 2.0) * pitch
                N = N_APEX + t
                # clear of the ground by GAP, and of the block below (same site, layer below) by GAP:
                # sites a row or a column apart are a pitch apart, so nothing else can touch
                zc = disk_max(z, E, N, R + GAP) + R + GAP
                if (i, j) in below:
                    zb, Rb = below[(i, j)]
                    zc = max(zc, zb + Rb + R + GAP)
                below[(i, j)] = (zc, R)
                q = random_quaternion(rng)
                blocks.append((names[k], (E - E_APEX, zc - Z_APEX, -(N - N_APEX)), q))
    # ---- check: no two bounding spheres overlap (sites are a pitch apart)
    P = np.array([b[1] for b in blocks])
    Rb = np.array([reach[b[0]] for b in blocks])
    d = np.linalg.norm(P[:, None] - P[None], axis=2) + np.eye(len(blocks)) * 1e9
    assert np.all(d >= Rb[:, None] + Rb[None] + GAP - 1e-6), "bounding spheres overlap"
    # ---- scenario
    ec_top, _ = centreline(t_top + pitch / 2)
    rel_E, rel_N = float(ec_top), N_APEX + t_top + pitch / 2
    rel = (rel_E - E_APEX, float(ground(z, rel_E, rel_N)) - Z_APEX, -(rel_N - N_APEX))
    _, de = centreline(0.0)
    dv = np.array([-float(de), 0.0, 1.0])   # map (dE, dN) = (-de, -1) going south -> world (-de, 0, 1)
    dv /= np.linalg.norm(dv)
    text = HEADER.format(n=nblocks, t0=RELEASE_T, t1=t_top, seed=seed, density=DENSITY)
    text += "\n".join(shape_text)
    text += "\n# ---------------------------------------------------------------- blocks (world frame, m)\n"
    for k, (shape, p, q) in enumerate(blocks):
        text += (f'[[bodies]]\nname = "b{k:03d}"\nshape = "{shape}"\nmaterial = "rock"\n'
                 f'position = {vec(p, 4)}\norientation = {vec(q, 9)}\n')
    rest_per = 0.4
    text += FOOTER.format(e=E_APEX, z=Z_APEX, n=N_APEX, rest_ke=rest_per * nblocks, rest_per=rest_per,
                          down=vec(dv, 6), rel=vec(rel, 3))
    (out / "valley.toml").write_text(text, encoding="utf-8", newline="\n")
    return {"blocks": len(blocks), "mass_t": sum(mass[b[0]] for b in blocks) / 1000.0, "pitch": pitch,
            "rows": rows, "t_top": t_top, "counts": dict(zip(names, counts)), "z_range": (z.min(), z.max()),
            "codes": {c: int((codes == c).sum()) for c in (ROCK, SCREE, FOREST)}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog=__doc__.split("\n\n", 2)[2])
    ap.add_argument("--out-dir", type=Path, default=ROOT / "scenarios" / "terrain",
                    help="where to write the files (default: scenarios/terrain/ of the repository)")
    ap.add_argument("--blocks", type=int, default=300, help="number of blocks (default: 300)")
    ap.add_argument("--seed", type=int, default=1, help="seed of the rock shapes, block shapes and orientations (default: 1)")
    ap.add_argument("--no-tif", action="store_true", help="do not write the GeoTIFF copy (needs dembox and tifffile)")
    a = ap.parse_args(argv)
    if a.blocks < 1:
        ap.error("--blocks: expected at least 1")
    info = build(a.out_dir, a.blocks, a.seed, not a.no_tif)
    print(f"{a.out_dir}: {info['blocks']} blocks ({info['mass_t']:.0f} t; "
          + ", ".join(f"{k} {v}" for k, v in info["counts"].items())
          + f"), {info['rows']} rows x {ACROSS} x {LAYERS} layers at a {info['pitch']:.2f} m pitch, "
          f"t = {RELEASE_T:.0f}-{info['t_top']:.0f} m; elevation {info['z_range'][0]:.1f}-{info['z_range'][1]:.1f} m; "
          f"cells rock {info['codes'][ROCK]}, scree {info['codes'][SCREE]}, forest {info['codes'][FOREST]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
