"""Fills: bodies generated inside a container box ([[fills]] in a scenario).

A fill becomes ordinary free bodies when the model is built (dembox.model.build_model
calls :func:`place_fills`; they follow the explicit [[bodies]]).  Reading the
scenario only checks the [[fills]] tables and resolves each fill's count on its
lattice (dembox/scenario/fill_lattice.py), so that it never loads Numba; this module
loads it (dembox/fill_kernels.py) only to place a random fill.  Two kinds:

* ``random``: bodies with uniformly random orientations on a loose lattice that
  starts at the container's ``bottom`` wall and goes on, layer after layer, away
  from it (beyond the container's opposite face if needed: a chute must then hold
  them); a stage drops and settles them.  Sites are ``spacing`` apart; when the
  spacing is smaller than the body's bounding-box diagonal, each site draws
  orientations until the body's bounding box clears its placed neighbours' and
  the walls by ``gap`` (a site where 256 draws fail stays empty).
* ``ordered``: bodies aligned with the container axes (``axes``), in rows and
  columns that fill the container's cross-section, layers stacked from the
  ``bottom`` wall; ``flips = true`` turns each one by a random 180 degree rotation
  about one of its own axes (or not at all), which leaves its bounding box in place.

Bulk density (reported by `dembox check` through :func:`fill_report` and in the
run file after the stages): the fill's total mass divided by the volume it
occupies up to the top of the pile, i.e. the container's inner cross-section
(the two axes parallel to the bottom wall) times the height of the highest
point of any of its bodies above the bottom wall's inner face.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import shapes as shp
from .scenario.errors import ScenarioError
from .scenario.fill_lattice import (  # noqa: F401  (shape_of ... stacking: the fills' geometry, here too)
    AXIS_LETTERS,
    FillError,
    Members,
    fill_members,
    default_gap,
    input_frame_vertices,
    min_extent,
    ordered_lattice,
    outer_box,
    random_lattice,
    shape_of,
    stacking,
)
from .scenario.model import BodySpec, ContainerSpec, FillSpec, ShapeSpec
from .shapes import quat_to_matrix as _qmat

#: candidate orientations drawn per site of a random fill
_TRIES = 256
#: 180 degree turns about the body axes (and the identity): each maps a box onto itself
_FLIPS = (np.diag([1.0, 1.0, 1.0]), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]),
          np.diag([-1.0, -1.0, 1.0]))


@dataclass(frozen=True)
class PlacedFill:
    """One [[fills]] entry with its bodies made."""
    spec: FillSpec                    # as read (count and first_body resolved)
    layout: tuple[int, int, int]      # sites along (stacking axis, cross axis a, b)
    bodies: tuple[BodySpec, ...]      # its bodies, indices spec.first_body ... + spec.count - 1


@dataclass(frozen=True)
class Placement:
    """The free bodies of a scenario once its fills are placed."""
    bodies: tuple[BodySpec, ...]      # every free body: the [[bodies]], then each fill's, in order
    fills: tuple[PlacedFill, ...]     # one per [[fills]] entry, in order
    shapes: dict = field(default_factory=dict)   # name -> dembox.shapes.Shape of the bodies that have
    #                                               their own: a jointed fill's blocks (BodySpec.shape
    #                                               names it; scale 1)


# --------------------------------------------------------------------------- frames
def _container_frame(c: ContainerSpec):
    return np.asarray(c.position, float), _qmat(c.orientation)


def _quat(R) -> np.ndarray:
    return shp.matrix_to_quat(R)


# --------------------------------------------------------------------------- placing
def place_fills(scenario) -> Placement:
    """Place the bodies of every fill of the scenario (deterministic: each fill draws from
    its own seed).  Raises ScenarioError, keyed by the fill, for a fill that cannot be made."""
    made, own = [], {}
    for f in scenario.fills:
        if f.type == "jointed":
            pf, shapes = place_jointed(scenario, f)
            own.update(shapes)
        else:
            pf = place_fill(scenario, f)
        made.append(pf)
    made = tuple(made)
    bodies = tuple(scenario.bodies) + tuple(b for pf in made for b in pf.bodies)
    return Placement(bodies=bodies, fills=made, shapes=own)


def fill_members_of(scenario, fill: FillSpec) -> Members:
    """The drawn bodies of a random or ordered fill (as read: fill.members; drawn again when
    the FillSpec was made without them)."""
    if isinstance(fill.members, Members):
        return fill.members
    return fill_members(fill, scenario.containers[fill.container],
                        [scenario.shapes[n] for n in fill.shape_names], scenario.materials[fill.material].density)


def place_fill(scenario, fill: FillSpec) -> PlacedFill:
    """Place the bodies of one fill of the scenario (its indices from fill.first_body).
    Raises ScenarioError (key fills[i].<key>) for a fill that cannot be made."""
    try:
        members = fill_members_of(scenario, fill)
        layout, bodies = place(fill, scenario.containers[fill.container], members,
                               scenario.materials[fill.material].density)
    except FillError as e:
        raise ScenarioError(f"fills[{fill.index}].{e.key}", e.expected, e.found, source=scenario.source) from None
    return PlacedFill(spec=fill, layout=layout, bodies=tuple(bodies))


def place(fill: FillSpec, container: ContainerSpec, members, density: float
          ) -> tuple[tuple[int, int, int], list[BodySpec]]:
    """(layout, bodies) of `fill`: its fill.count bodies, indices from fill.first_body.
    members: the fill's drawn bodies (fill_lattice.Members), or the ShapeSpec of a fill of one shape.

    Raises FillError for a fill that cannot be made."""
    if isinstance(members, ShapeSpec):
        members = fill_members(fill, container, [members], density)
    shape = members.shapes[0]
    mixed = not members.uniform and len(members.kind)
    mass = density * (float(np.mean(members.volumes())) if mixed else shape.volume)
    if fill.type == "ordered":
        layout, sites, rots = _ordered_sites(fill, container, shape, mass, members)
    else:
        layout, sites, rots = _random_sites(fill, container, shape, mass, members)
    if len(sites) != fill.count:
        raise RuntimeError(f"fill '{fill.name}': {len(sites)} bodies placed, {fill.count} resolved when read")
    first_index = fill.first_body
    pos0, Rc = _container_frame(container)
    names = fill.shape_names
    bodies = []
    for k, (site, R_user_local, com_offset_local) in enumerate(zip(sites, rots[0], rots[1])):
        R_user = Rc @ R_user_local
        q_user = _quat(R_user)
        com = pos0 + Rc @ (site + com_offset_local)
        bodies.append(BodySpec(index=first_index + k, name=f"{fill.name}[{k}]",
                               shape=names[int(members.kind[k])], material=fill.material,
                               position=tuple(float(x) for x in com),  # type: ignore[arg-type]
                               orientation=tuple(float(x) for x in q_user),  # type: ignore[arg-type]
                               fill=fill.index, scale=float(members.scale[k])))
    return layout, bodies


def place_jointed(scenario, fill: FillSpec):
    """(PlacedFill, {shape name: Shape}) of a jointed fill: one body per cell of its cut mass
    (dembox.blocks.jointed), its core the cell eroded by the fill's radius, given in the world
    frame (orientation identity: the body's principal frame comes from its shape)."""
    from .blocks import jointed as jt

    mass = fill.members
    if not isinstance(mass, jt.JointedMass):
        raise RuntimeError(f"fill '{fill.name}': the jointed mass was not cut (scenario read without files?)")
    bodies, shapes = [], {}
    for k, cell in enumerate(mass.cells):
        name = f"{fill.name}[{k}]"
        core = jt.cell_core(cell, fill.radius)
        s = shp.polyhedron_shape(name, core, None, fill.radius)
        shapes[name] = s
        bodies.append(BodySpec(index=fill.first_body + k, name=name, shape=name, material=fill.material,
                               position=tuple(float(x) for x in s.frame_offset),  # type: ignore[arg-type]
                               orientation=(1.0, 0.0, 0.0, 0.0), fill=fill.index))
    return PlacedFill(spec=fill, layout=(len(bodies), 1, 1), bodies=tuple(bodies)), shapes


def _ordered_sites(fill, container, shape, mass, members=None):
    lat = ordered_lattice(fill, container, shape, mass, members)
    h, sgn, a, b = lat.h, lat.sgn, lat.a, lat.b
    L, gap, M, e, c_in = lat.L, fill.gap, lat.M, lat.e, lat.c_in
    counts, per_layer, pitch_h, pitch = lat.counts, lat.per_layer, lat.pitch_h, lat.pitch
    count, layers = lat.count, lat.layers
    uniform = members is None or members.uniform
    if not uniform:
        blo, bhi = members.boxes("input")
        c_own = 0.5 * (blo + bhi)
    rng = np.random.default_rng(fill.seed)
    # its own generator, so that a fill without jitter keeps the flips it always had
    shift = np.random.default_rng([fill.seed, 1])
    sites, rots, offs = [], [], []
    for k in range(count):
        layer, rest = divmod(k, per_layer)
        i, j = divmod(rest, counts[b])
        site = np.zeros(3)
        site[a] = -L[a] / 2 + (i + 0.5) * pitch[a]
        site[b] = -L[b] / 2 + (j + 0.5) * pitch[b]
        site[h] = sgn * (-L[h] / 2 + gap + 0.5 * e[h] + layer * pitch_h)
        if fill.jitter > 0.0:
            site[a] += shift.uniform(-fill.jitter, fill.jitter)
            site[b] += shift.uniform(-fill.jitter, fill.jitter)
        F = _FLIPS[int(rng.integers(4))] if fill.flips else _FLIPS[0]
        R = M @ F
        sites.append(site)
        rots.append(R)
        if uniform:
            offs.append(R @ (np.asarray(shape.frame_offset, float) - c_in))
        else:               # the body's own box centred on the site (its input frame scaled)
            sk = members.scale[k]
            s_k = members.shapes[int(members.kind[k])]
            offs.append(R @ (np.asarray(s_k.frame_offset, float) * sk - c_own[k]))
    return (layers, counts[a], counts[b]), sites, (rots, offs)


def _random_sites(fill, container, shape, mass, members=None):
    from .fill_kernels import try_site

    lat = random_lattice(fill, container, shape, mass, members)
    h, sgn, a, b = lat.h, lat.sgn, lat.a, lat.b
    L, gap, half, c_body, diag, safe = lat.L, fill.gap, lat.half, lat.c_body, lat.diag, lat.safe
    spacing, n, pitch, per_layer, count = lat.spacing, lat.n, lat.pitch, lat.per_layer, lat.count
    rng = np.random.default_rng(fill.seed)
    checked = spacing < safe
    hg = half + 0.5 * gap                       # boxes kept gap apart
    reach = int(math.ceil((diag + gap) / min(spacing, *pitch.values())))
    grid = np.full((max(4, 2 * (-(-count // per_layer))), n[a], n[b]), -1, np.int64)
    centres = np.zeros((count, 3))
    prot = np.zeros((count, 3, 3))
    R = np.zeros((3, 3))
    R_frame = shp.quat_to_matrix(shape.frame_rotation)
    uniform = members is None or members.uniform
    if uniform:
        own_half = np.broadcast_to(half, (count, 3))
        own_c = np.broadcast_to(c_body, (count, 3))
        frames = None
    else:
        blo, bhi = members.boxes("body")
        own_half = 0.5 * (bhi - blo)
        own_c = 0.5 * (blo + bhi)
        frames = [shp.quat_to_matrix(s.frame_rotation) for s in members.shapes]
    halves = np.zeros((count, 3))                # each placed body's box, widened by half the gap
    sites, rots, offs = [], [], []
    site_no, empty = 0, 0
    while len(sites) < count:
        layer, rest = divmod(site_no, per_layer)
        i, j = divmod(rest, n[b])
        site_no += 1
        site = np.zeros(3)
        site[a] = -L[a] / 2 + (i + 0.5) * pitch[a]
        site[b] = -L[b] / 2 + (j + 0.5) * pitch[b]
        site[h] = sgn * (-L[h] / 2 + 0.5 * spacing + layer * spacing)
        # room to the walls: along a and b on both sides, along h towards the bottom only
        room = np.array([site[a] + L[a] / 2, L[a] / 2 - site[a], site[b] + L[b] / 2, L[b] / 2 - site[b],
                         sgn * site[h] + L[h] / 2]) - gap
        if layer >= grid.shape[0]:
            grid = np.concatenate([grid, np.full_like(grid, -1)])
        cands = rng.normal(size=(_TRIES if checked else 1, 4))
        m = len(sites)
        h_m = own_half[m]
        hg_m = h_m + 0.5 * gap if not uniform else hg
        k = try_site(site, layer, i, j, cands, grid, centres, prot, np.ascontiguousarray(h_m), hg_m, halves,
                     room, a, b, h, reach if checked else -1, R)
        if k < 0:
            empty += 1
            if empty > 4 * count + 100:
                raise FillError("spacing", f"a lattice pitch where bodies find room (sites stay empty: "
                                f"{empty} of {site_no})", f"{spacing:.6g} m")
            continue
        grid[layer, i, j] = m
        centres[m] = site
        prot[m] = R
        halves[m] = hg_m
        sites.append(site)
        # R turns principal axes into container axes; the user orientation is R R_frame^T
        if uniform:
            rots.append(R @ R_frame.T)
            offs.append(-(R @ c_body))
        else:
            rots.append(R @ frames[int(members.kind[m])].T)
            offs.append(-(R @ own_c[m]))
    layers = -(-site_no // per_layer)
    return (layers, n[a], n[b]), sites, (rots, offs)


# --------------------------------------------------------------------------- measuring
def pile_measure(fill: FillSpec, container: ContainerSpec, shapes, masses, positions: np.ndarray,
                 quats: np.ndarray) -> dict:
    """Mass, height, volume and bulk density of a fill's bodies.

    shapes: the Shape of every body (or one Shape for all); masses: kg, every body's (or one
    for all); positions: (n, 3) centres of mass; quats: (n, 4) orientations of the body
    (principal) frames, as the engine holds them.  Height: the highest point of any body
    above the bottom wall's inner face (along the inward normal)."""
    h, sgn, a, b = stacking(container, fill.bottom)
    pos0, Rc = _container_frame(container)
    L = np.asarray(container.size, float)
    d = sgn * Rc[:, h]                                       # inward normal of the bottom wall
    wall_point = pos0 - d * (L[h] / 2)
    n = len(positions)
    R = shp.quat_to_matrix(np.asarray(quats, float)).reshape(n, 3, 3)
    rel = np.asarray(positions, float).reshape(n, 3) - wall_point
    if not isinstance(shapes, shp.Shape) and len(shapes) and all(x is shapes[0] for x in shapes):
        shapes = shapes[0]                                   # one shape: as it always was measured
        if np.ndim(masses) and len(masses) and np.all(np.asarray(masses) == masses[0]):
            masses = float(masses[0])
    if isinstance(shapes, shp.Shape):
        V = np.asarray(shapes.vertices, float)               # (nv, 3), body frame
        along = np.einsum("nij,vj,i->nv", R, V, d).max(axis=1) + rel @ d + shapes.radius if n else np.zeros(0)
    else:
        along = np.array([float(np.max(np.asarray(s.vertices, float) @ (R[k].T @ d))) + s.radius
                          for k, s in enumerate(shapes)]) + rel @ d if n else np.zeros(0)
    height = float(along.max()) if along.size else 0.0
    mass = float(np.sum(masses)) if np.ndim(masses) else float(masses) * n
    volume = float(L[a] * L[b] * height)
    return {"count": int(n), "mass": float(mass), "height": height, "volume": volume,
            "bulk_density": mass / volume if volume > 0 else float("nan")}


def _placed(scenario, fill, placed):
    """The PlacedFill of `fill` (a FillSpec or a PlacedFill): from `placed` (one per
    [[fills]] entry, e.g. Model.fills) when given, else placed now."""
    if isinstance(fill, PlacedFill):
        return fill
    if placed is not None:
        return placed[fill.index]
    return place_fill(scenario, fill)


def body_shape(bd: BodySpec, base: dict, own=None) -> tuple[str, "shp.Shape"]:
    """(shape name, Shape) of a free body as the model holds it: its own shape (own: the
    Placement's shapes, a jointed fill's blocks), or base[bd.shape] (the scenario's shapes,
    built) at its scale, named "<shape>@<body>" when scaled (a fill's sizes)."""
    if bd.scale != 1.0:
        name = f"{bd.shape}@{bd.name}"
        return name, shp.scaled_shape(base[bd.shape], bd.scale, name)
    if own and bd.shape in own:
        return bd.shape, own[bd.shape]
    return bd.shape, base[bd.shape]


def body_shapes_of(scenario, bodies, own=None) -> list:
    """The Shape of each BodySpec as the model builds it (body_shape; own: the Placement's
    shapes of the bodies that have their own)."""
    base = {n: shape_of(scenario.shapes[n]) for n in {bd.shape for bd in bodies}
            if not (own and n in own) and n in scenario.shapes}
    return [body_shape(bd, base, own)[1] for bd in bodies]


def measure_scenario_fill(scenario, fill, placed=None, own=None) -> dict:
    """pile_measure of a fill as placed.

    fill: a PlacedFill, or a FillSpec of the scenario, whose bodies are then taken from
    `placed` (one PlacedFill per [[fills]] entry: Model.fills) or, without it, placed here."""
    pf = _placed(scenario, fill, placed)
    fill = pf.spec
    bodies = pf.bodies
    shapes = body_shapes_of(scenario, bodies, own)
    rho = scenario.materials[fill.material].density
    masses = np.array([rho * s.volume for s in shapes])
    pos = np.array([bd.position for bd in bodies], float).reshape(-1, 3)
    q_user = np.array([bd.orientation for bd in bodies], float).reshape(-1, 4)
    q = shp.quat_multiply(q_user, np.array([s.frame_rotation for s in shapes], float).reshape(-1, 4))
    if fill.type == "jointed":
        return jointed_measure(fill, masses, shapes)
    return pile_measure(fill, scenario.containers[fill.container], shapes, masses, pos, q)


def jointed_measure(fill: FillSpec, masses, shapes) -> dict:
    """Count, mass, volume and bulk density (mass over the region's volume) of a jointed fill."""
    mass = float(np.sum(masses))
    jm = fill.members
    region = float(jm.region_volume)
    return {"count": len(shapes), "mass": mass, "height": float("nan"), "volume": region,
            "bulk_density": mass / region if region > 0 else float("nan"),
            "solid_volume": float(sum(s.volume for s in shapes))}


def fill_report(scenario, placed=None, own=None) -> list[str]:
    """Lines describing every fill (for `dembox check`): layout, mass, bulk density as placed.

    placed: one PlacedFill per [[fills]] entry (Model.fills), own: the Placement's shapes;
    without them the fills are placed here."""
    if placed is None:
        pl = place_fills(scenario)
        placed, own = pl.fills, pl.shapes
    lines = []
    for pf in placed:
        f = pf.spec
        m = measure_scenario_fill(scenario, pf, own=own)
        if f.type == "jointed":
            lines += _jointed_lines(scenario, f, m, pf, own)
            continue
        c = scenario.containers[f.container]
        nh, na, nb = pf.layout
        how = (f"{nh} layers of {na} x {nb}" if f.type == "ordered"
               else f"random orientations on a {nh} x {na} x {nb} lattice, seed {f.seed}")
        target = ""
        if f.bulk_density is not None:
            target = f" (target {f.bulk_density:g} kg/m3)"
        elif f.bulk_volume is not None:
            target = f" (target volume {f.bulk_volume:g} m3)"
        what = f.shape if len(f.shape_names) == 1 else "[" + ", ".join(f.shape_names) + "]"
        lines.append(f"fill '{f.name}': {f.type}, {f.count} x {what} ({f.material}) in '{c.name}' "
                     f"on its {f.bottom}, {how}{', random flips' if f.flips else ''}")
        lines += _mixture_lines(scenario, f, pf, own)
        lines.append(f"  mass {m['mass']:.6g} kg; pile {m['height']:.4g} m high above the {f.bottom}, "
                     f"bulk volume {m['volume']:.6g} m3; bulk density as placed {m['bulk_density']:.6g} kg/m3"
                     f"{target}")
    return lines


def _mixture_lines(scenario, f: FillSpec, pf: PlacedFill, own) -> list[str]:
    if len(f.shape_names) == 1 and f.sizes is None:
        return []
    from .scenario.fill_lattice import equivalent_diameters
    shapes = body_shapes_of(scenario, pf.bodies, own)
    vol = np.array([s.volume for s in shapes])
    names = np.array([bd.shape for bd in pf.bodies])
    out = []
    if len(f.shape_names) > 1:
        parts = []
        for k, n in enumerate(f.shape_names):
            sel = names == n
            parts.append(f"{n} {int(sel.sum())} ({sel.mean():.1%} by count, {vol[sel].sum() / vol.sum():.1%} by "
                         f"volume; asked {f.fractions[k]:.1%} by {f.fractions_by})")
        out.append("  mixture: " + "; ".join(parts))
    if f.sizes is not None:
        d = equivalent_diameters(shapes)
        q = np.percentile(d, [10, 50, 90])
        out.append(f"  sizes: {f.sizes.describe()}; drawn d10 {q[0]:.4g} m, d50 {q[1]:.4g} m, d90 {q[2]:.4g} m, "
                   f"from {d.min():.4g} to {d.max():.4g} m")
    return out


def _joint_text(js) -> str:
    how = (f"dip {js.dip_deg:g} towards {js.dip_direction_deg:g}" if js.normal is None
           else "normal [" + ", ".join(f"{x:g}" for x in js.normal) + "]")
    extra = "".join([f", offset {js.offset:g} m" if js.offset else "",
                     ", random offset" if js.random_offset else "",
                     f", scatter {js.scatter:g}" if js.scatter else ""])
    return f"{how}, {js.spacing:g} m apart{extra}"


def _jointed_lines(scenario, f: FillSpec, m: dict, pf: PlacedFill, own) -> list[str]:
    jm = f.members
    where = f"container '{f.container}'" if f.container else "its region"
    shapes = body_shapes_of(scenario, pf.bodies, own)
    nv = np.array([s.nv for s in shapes])
    vols = np.array([s.volume for s in shapes])
    sets = "; ".join(_joint_text(js) for js in f.joints)
    lines = [f"fill '{f.name}': jointed, {f.count} blocks ({f.material}) cut from {where} "
             f"({jm.region_volume:.6g} m3) by {len(f.joints)} joint sets: {sets}",
             f"  joints crossing the region per set: {', '.join(str(n) for n in jm.planes_per_set)}; "
             f"blocks of {nv.min()} to {nv.max()} core vertices, volumes {vols.min():.4g} to {vols.max():.4g} m3 "
             f"(median {np.median(vols):.4g}), radius {f.radius:g} m",
             f"  dropped {jm.dropped} slivers (below {jm.min_volume:.3g} m3 or no core) ({jm.dropped_volume / jm.region_volume:.3%} of the region's volume); "
             f"mass {m['mass']:.6g} kg, solid volume {m['solid_volume']:.6g} m3 (rounded edges), "
             f"bulk density {m['bulk_density']:.6g} kg/m3 over the region"]
    return lines


def fill_measures_from_state(scenario, model, pos: np.ndarray, quat: np.ndarray) -> dict:
    """{fill name: pile_measure} for the engine state arrays (free bodies first)."""
    out = {}
    for f in scenario.fills:
        sl = slice(f.first_body, f.first_body + f.count)
        shapes = [model.shapes[model.body_shape[b]] for b in range(f.first_body, f.first_body + f.count)]
        masses = np.asarray(model.geometry.mass[sl], float)
        if f.type == "jointed":
            out[f.name] = jointed_measure(f, masses, shapes)
            continue
        out[f.name] = pile_measure(f, scenario.containers[f.container], shapes, masses, pos[sl], quat[sl])
    return out
