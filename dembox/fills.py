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
from dataclasses import dataclass

import numpy as np

from . import shapes as shp
from .scenario.errors import ScenarioError
from .scenario.fill_lattice import (  # noqa: F401  (shape_of ... stacking: the fills' geometry, here too)
    AXIS_LETTERS,
    FillError,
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


# --------------------------------------------------------------------------- frames
def _container_frame(c: ContainerSpec):
    return np.asarray(c.position, float), _qmat(c.orientation)


def _quat(R) -> np.ndarray:
    return shp.matrix_to_quat(R)


# --------------------------------------------------------------------------- placing
def place_fills(scenario) -> Placement:
    """Place the bodies of every fill of the scenario (deterministic: each fill draws from
    its own seed).  Raises ScenarioError, keyed by the fill, for a fill that cannot be made."""
    made = tuple(place_fill(scenario, f) for f in scenario.fills)
    bodies = tuple(scenario.bodies) + tuple(b for pf in made for b in pf.bodies)
    return Placement(bodies=bodies, fills=made)


def place_fill(scenario, fill: FillSpec) -> PlacedFill:
    """Place the bodies of one fill of the scenario (its indices from fill.first_body).
    Raises ScenarioError (key fills[i].<key>) for a fill that cannot be made."""
    try:
        layout, bodies = place(fill, scenario.containers[fill.container], scenario.shapes[fill.shape],
                               scenario.materials[fill.material].density)
    except FillError as e:
        raise ScenarioError(f"fills[{fill.index}].{e.key}", e.expected, e.found, source=scenario.source) from None
    return PlacedFill(spec=fill, layout=layout, bodies=tuple(bodies))


def place(fill: FillSpec, container: ContainerSpec, shape_spec: ShapeSpec, density: float
          ) -> tuple[tuple[int, int, int], list[BodySpec]]:
    """(layout, bodies) of `fill`: its fill.count bodies, indices from fill.first_body.

    Raises FillError for a fill that cannot be made."""
    shape = shape_of(shape_spec)
    mass = density * shape.volume
    if fill.type == "ordered":
        layout, sites, rots = _ordered_sites(fill, container, shape, mass)
    else:
        layout, sites, rots = _random_sites(fill, container, shape, mass)
    if len(sites) != fill.count:
        raise RuntimeError(f"fill '{fill.name}': {len(sites)} bodies placed, {fill.count} resolved when read")
    first_index = fill.first_body
    pos0, Rc = _container_frame(container)
    bodies = []
    for k, (site, R_user_local, com_offset_local) in enumerate(zip(sites, rots[0], rots[1])):
        R_user = Rc @ R_user_local
        q_user = _quat(R_user)
        com = pos0 + Rc @ (site + com_offset_local)
        bodies.append(BodySpec(index=first_index + k, name=f"{fill.name}[{k}]", shape=fill.shape,
                               material=fill.material,
                               position=tuple(float(x) for x in com),  # type: ignore[arg-type]
                               orientation=tuple(float(x) for x in q_user),  # type: ignore[arg-type]
                               fill=fill.index))
    return layout, bodies


def _ordered_sites(fill, container, shape, mass):
    lat = ordered_lattice(fill, container, shape, mass)
    h, sgn, a, b = lat.h, lat.sgn, lat.a, lat.b
    L, gap, M, e, c_in = lat.L, fill.gap, lat.M, lat.e, lat.c_in
    counts, per_layer, pitch_h, pitch = lat.counts, lat.per_layer, lat.pitch_h, lat.pitch
    count, layers = lat.count, lat.layers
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
        offs.append(R @ (np.asarray(shape.frame_offset, float) - c_in))
    return (layers, counts[a], counts[b]), sites, (rots, offs)


def _random_sites(fill, container, shape, mass):
    from .fill_kernels import try_site

    lat = random_lattice(fill, container, shape, mass)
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
        k = try_site(site, layer, i, j, cands, grid, centres, prot, half, hg, room, a, b, h,
                     reach if checked else -1, R)
        if k < 0:
            empty += 1
            if empty > 4 * count + 100:
                raise FillError("spacing", f"a lattice pitch where bodies find room (sites stay empty: "
                                f"{empty} of {site_no})", f"{spacing:.6g} m")
            continue
        m = len(sites)
        grid[layer, i, j] = m
        centres[m] = site
        prot[m] = R
        sites.append(site)
        # R turns principal axes into container axes; the user orientation is R R_frame^T
        rots.append(R @ R_frame.T)
        offs.append(-(R @ c_body))
    layers = -(-site_no // per_layer)
    return (layers, n[a], n[b]), sites, (rots, offs)


# --------------------------------------------------------------------------- measuring
def pile_measure(fill: FillSpec, container: ContainerSpec, shape, mass_each: float,
                 positions: np.ndarray, quats: np.ndarray) -> dict:
    """Mass, height, volume and bulk density of a fill's bodies.

    positions: (n, 3) centres of mass; quats: (n, 4) orientations of the body
    (principal) frames, as the engine holds them.  Height: the highest point of any
    body above the bottom wall's inner face (along the inward normal)."""
    h, sgn, a, b = stacking(container, fill.bottom)
    pos0, Rc = _container_frame(container)
    L = np.asarray(container.size, float)
    d = sgn * Rc[:, h]                                       # inward normal of the bottom wall
    wall_point = pos0 - d * (L[h] / 2)
    R = shp.quat_to_matrix(np.asarray(quats, float))        # (n, 3, 3)
    rel = np.asarray(positions, float) - wall_point
    V = np.asarray(shape.vertices, float)                   # (nv, 3), body frame
    along = np.einsum("nij,vj,i->nv", R, V, d).max(axis=1) + rel @ d + shape.radius
    height = float(along.max()) if along.size else 0.0
    mass = mass_each * len(positions)
    volume = float(L[a] * L[b] * height)
    return {"count": int(len(positions)), "mass": float(mass), "height": height, "volume": volume,
            "bulk_density": mass / volume if volume > 0 else float("nan")}


def _placed(scenario, fill, placed):
    """The PlacedFill of `fill` (a FillSpec or a PlacedFill): from `placed` (one per
    [[fills]] entry, e.g. Model.fills) when given, else placed now."""
    if isinstance(fill, PlacedFill):
        return fill
    if placed is not None:
        return placed[fill.index]
    return place_fill(scenario, fill)


def measure_scenario_fill(scenario, fill, placed=None) -> dict:
    """pile_measure of a fill as placed.

    fill: a PlacedFill, or a FillSpec of the scenario, whose bodies are then taken from
    `placed` (one PlacedFill per [[fills]] entry: Model.fills) or, without it, placed here."""
    pf = _placed(scenario, fill, placed)
    fill = pf.spec
    spec = scenario.shapes[fill.shape]
    shape = shape_of(spec)
    mass = scenario.materials[fill.material].density * shape.volume
    bodies = pf.bodies
    pos = np.array([bd.position for bd in bodies], float).reshape(-1, 3)
    q_user = np.array([bd.orientation for bd in bodies], float).reshape(-1, 4)
    q = shp.quat_multiply(q_user, np.asarray(shape.frame_rotation, float))
    return pile_measure(fill, scenario.containers[fill.container], shape, mass, pos, q)


def fill_report(scenario, placed=None) -> list[str]:
    """Lines describing every fill (for `dembox check`): layout, mass, bulk density as placed.

    placed: one PlacedFill per [[fills]] entry (Model.fills); without it the fills are placed here."""
    if placed is None:
        placed = place_fills(scenario).fills
    lines = []
    for pf in placed:
        f = pf.spec
        m = measure_scenario_fill(scenario, pf)
        c = scenario.containers[f.container]
        nh, na, nb = pf.layout
        how = (f"{nh} layers of {na} x {nb}" if f.type == "ordered"
               else f"random orientations on a {nh} x {na} x {nb} lattice, seed {f.seed}")
        target = ""
        if f.bulk_density is not None:
            target = f" (target {f.bulk_density:g} kg/m3)"
        elif f.bulk_volume is not None:
            target = f" (target volume {f.bulk_volume:g} m3)"
        lines.append(f"fill '{f.name}': {f.type}, {f.count} x {f.shape} ({f.material}) in '{c.name}' "
                     f"on its {f.bottom}, {how}{', random flips' if f.flips else ''}")
        lines.append(f"  mass {m['mass']:.6g} kg; pile {m['height']:.4g} m high above the {f.bottom}, "
                     f"bulk volume {m['volume']:.6g} m3; bulk density as placed {m['bulk_density']:.6g} kg/m3"
                     f"{target}")
    return lines


def fill_measures_from_state(scenario, model, pos: np.ndarray, quat: np.ndarray) -> dict:
    """{fill name: pile_measure} for the engine state arrays (free bodies first)."""
    out = {}
    for f in scenario.fills:
        shape = model.shapes[f.shape]
        sl = slice(f.first_body, f.first_body + f.count)
        mass = float(model.geometry.mass[f.first_body]) if f.count else 0.0
        out[f.name] = pile_measure(f, scenario.containers[f.container], shape, mass, pos[sl], quat[sl])
    return out
