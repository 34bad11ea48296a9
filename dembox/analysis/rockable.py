"""A run's scene for Rockable (or ExaDEM) users: the shape library (.shp) of its bodies and a
Rockable conf-file placing them as in one snapshot (docs/shapes.md, "Back to Rockable").

* ``<stem>.shp``: one Rockable shape per distinct core of the run's free bodies (named after
  its first body's shape, '@' and blanks kept out), and one per support that is a plate or a
  box; vertices in the body's principal frame centred on its centre of mass, the exact
  swept volume and I/m with ``preCompDone y`` (dembox.blocks.shp_from_shape), so that
  Rockable takes the mass properties as dembox computed them.  A plate (a rectangle
  support) is a 4-vertex, 1-face shape of its radius; a terrain surface is left out (it
  is no Rockable shape; the conf-file says so).
* ``<stem>.conf``: header, time, the contact law of the run (``forceLaw Avalanche``:
  knContact, en2Contact, ktContact, muContact per pair of groups, group = material index),
  densities, gravity, ``shapeFile``, ``nDriven`` (the supports, first) and ``Particles``
  with each body's position (its centre of mass), velocity, orientation (body frame ->
  world) and angular velocity at the snapshot; accelerations zero.  Written, not run
  through Rockable here: check it with your Rockable version.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from .. import shapes as shp
from .geometry import free_bodies, supports


def _token(name: str) -> str:
    t = re.sub(r"[\s<>]+", "_", str(name)).replace("@", "_at_")
    return t or "shape"


def _shape_of(geo, b: int, name: str):
    v = geo.vertices[geo.vert_start[b]:geo.vert_start[b + 1]]
    r = float(geo.radius[b])
    if v.shape[0] == 1:
        return shp.sphere_shape(name, r)
    f0, f1 = geo.face_start[b], geo.face_start[b + 1]
    loops = [list(geo.face_vertex[geo.face_offsets[f]:geo.face_offsets[f + 1]]) for f in range(f0, f1)]
    return shp.polyhedron_shape(name, v, loops, r)


def _plate(name: str, geo, b: int):
    """A support core that is no closed polyhedron (a rectangle): its vertices, edges and faces."""
    from ..blocks import ShpShape
    v = np.array(geo.vertices[geo.vert_start[b]:geo.vert_start[b + 1]], float)
    e = np.array(geo.edges[geo.edge_start[b]:geo.edge_start[b + 1]], np.int64)
    f0 = geo.face_start[b]
    face = tuple(int(i) for i in geo.face_vertex[geo.face_offsets[f0]:geo.face_offsets[f0 + 1]])
    r = float(geo.radius[b])
    lo, hi = v.min(axis=0), v.max(axis=0)
    return ShpShape(name=name, radius=r, vertices=v, edges=e, faces=(face,), volume=0.0,
                    obb_extent=0.5 * (hi - lo) + r, obb_center=0.5 * (hi + lo), pre_comp_done="y")


def export_rockable(run, path, row: int = -1, gravity=None, absent=()) -> tuple[Path, Path, list[str]]:
    """Write <path>.shp and <path>.conf (path without suffix, or ending in .shp; its directory
    made) of the run at snapshot row `row` (gravity: m/s2, the run's then; absent: the names of
    the supports removed by then, left out); returns (shp path, conf path, notes)."""
    from ..blocks import shp_from_shape, write_shp

    p = Path(path)
    stem = p.with_suffix("") if p.suffix.lower() in (".shp", ".conf") else p
    shp_path, conf_path = stem.with_suffix(".shp"), stem.with_suffix(".conf")
    shp_path.parent.mkdir(parents=True, exist_ok=True)
    geo = free_bodies(run)
    sgeo, spos, squat = supports(run)
    notes = []
    library, shape_of_body, seen = [], [], {}
    for b in range(geo.n):
        v = geo.vertices[geo.vert_start[b]:geo.vert_start[b + 1]]
        key = (v.tobytes(), float(geo.radius[b]))
        if key not in seen:
            base = _token(geo.shape[b] if b < len(geo.shape) else f"body{b}")
            name = base if base not in {s.name for s in library} else f"{base}_{len(library)}"
            library.append(shp_from_shape(_shape_of(geo, b, name)))
            seen[key] = name
        shape_of_body.append(seen[key])
    terrain = set(getattr(run, "terrain_names", []) or [])
    driven = []
    for k in range(sgeo.n):
        name = _token(sgeo.names[k])
        if sgeo.names[k] in absent:
            continue
        if sgeo.names[k] in terrain:
            notes.append(f"support '{sgeo.names[k]}' is a terrain surface: left out of the Rockable scene")
            continue
        if sgeo.closed[k]:
            library.append(shp_from_shape(_shape_of(sgeo, k, name)))
        else:
            library.append(_plate(name, sgeo, k))
        driven.append((k, name))
    write_shp(shp_path, library)

    r = row if row >= 0 else run.rows("snapshots") + row
    snap = run.series("snapshots", rows=slice(r, r + 1))
    t = float(np.asarray(snap["time"]).ravel()[0])
    pos = np.asarray(snap["position"], float).reshape(-1, 3)
    quat = np.asarray(snap["orientation"], float).reshape(-1, 4)
    vel = np.asarray(snap["velocity"], float).reshape(-1, 3) if "velocity" in snap else np.zeros_like(pos)
    w = np.asarray(snap["angular_velocity"], float).reshape(-1, 3) if "angular_velocity" in snap \
        else np.zeros_like(pos)
    m = run.model
    mats = str(m["materials"]["name"]).split("\n")
    dens = np.asarray(m["materials"]["density"], float)
    group = {name: k for k, name in enumerate(mats)}
    body_mat = str(m["bodies"]["material"]).split("\n")
    sup_mat = str(m["supports"]["material"]).split("\n")
    law = m["interactions"]
    g = gravity
    lines = ["Rockable 29-11-2018", f"# written by dembox export --shp from {Path(run.path).name if hasattr(run, 'path') else 'a run file'}"
             f", snapshot at t = {t:.9g} s; SI units", f"t {t:.17g}", f"dt {float(run.attrs.get('dt', 1e-6)):.17g}",
             f"tmax {t + 1.0:.17g}", "interVerlet 0.01", "interConf 0.05",
             f"DVerlet {2.0 * float(np.max(geo.radius)) if geo.n else 0.01:.6g}",
             f"dVerlet {float(np.max(geo.radius)) if geo.n else 0.005:.6g}", "forceLaw Avalanche"]
    for a in range(len(mats)):
        lines.append(f"density {a} {dens[a]:.17g}")
    for a in range(len(mats)):
        for c in range(a, len(mats)):
            if np.asarray(law["kn"])[a, c] > 0:
                lines += [f"knContact {a} {c} {np.asarray(law['kn'])[a, c]:.17g}",
                          f"en2Contact {a} {c} {np.asarray(law['en2'])[a, c]:.17g}",
                          f"ktContact {a} {c} {np.asarray(law['kt'])[a, c]:.17g}",
                          f"muContact {a} {c} {np.asarray(law['mu'])[a, c]:.17g}"]
    if g is not None:
        lines.append("gravity " + " ".join(f"{x:.17g}" for x in np.asarray(g, float).ravel()))
    lines += [f"shapeFile {shp_path.name}", f"nDriven {len(driven)}", f"Particles {len(driven) + geo.n}"]

    def particle(name, grp, p, v, q, om):
        f = lambda a: " ".join(f"{x:.17g}" for x in a)  # noqa: E731
        return f"{name} {grp} 0 1 {f(p)} {f(v)} 0 0 0 {f(q)} {f(om)} 0 0 0"
    for k, name in driven:
        lines.append(particle(name, group[sup_mat[k]], spos[k], np.zeros(3), squat[k], np.zeros(3)))
    for b in range(geo.n):
        lines.append(particle(shape_of_body[b], group[body_mat[b]], pos[b], vel[b], quat[b], w[b]))
    conf_path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return shp_path, conf_path, notes
