"""Fills: bodies generated inside a container box ([[fills]] in a scenario).

A fill expands into ordinary free bodies when the scenario is read (they are the
scenario's bodies, listed after the explicit [[bodies]]).  Two kinds:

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
from dataclasses import replace

import numpy as np
import dembox.engine  # noqa: F401,E402  (the kernel cache set-up, before any @njit below)
from numba import njit

from . import shapes as shp
from .shapes import quat_to_matrix as _qmat
from .scenario.model import WALL_FACES, BodySpec, ContainerSpec, FillSpec, ShapeSpec

AXIS_LETTERS = ("x", "y", "z")
#: candidate orientations drawn per site of a random fill
_TRIES = 256
#: 180 degree turns about the body axes (and the identity): each maps a box onto itself
_FLIPS = (np.diag([1.0, 1.0, 1.0]), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]),
          np.diag([-1.0, -1.0, 1.0]))


class FillError(Exception):
    """A fill that cannot be made; key is the fill key at fault ('count', 'spacing', ...)."""

    def __init__(self, key: str, expected: str, found: str):
        super().__init__(f"{key}: expected {expected}, found {found}")
        self.key = key
        self.expected = expected
        self.found = found


# --------------------------------------------------------------------------- shapes
def shape_of(spec: ShapeSpec) -> "shp.Shape":
    """The dembox.shapes Shape of a scenario shape (as the model builds it)."""
    if spec.type == "box":
        return shp.box_shape(spec.name, spec.size, spec.radius)
    if spec.type == "sphere":
        return shp.sphere_shape(spec.name, spec.radius)
    faces = None if spec.faces is None else [list(f) for f in spec.faces]
    return shp.polyhedron_shape(spec.name, np.asarray(spec.vertices, float), faces, spec.radius)


def input_frame_vertices(shape) -> np.ndarray:
    """Core vertices in the frame the user gave them in (box, sphere: the body frame)."""
    R = shp.quat_to_matrix(shape.frame_rotation)
    return np.asarray(shape.frame_offset, float) + np.asarray(shape.vertices, float) @ R.T


def outer_box(vertices: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) of the axis-aligned box around the swept body (vertices +- radius)."""
    v = np.asarray(vertices, float).reshape(-1, 3)
    return v.min(axis=0) - radius, v.max(axis=0) + radius


def min_extent(spec: ShapeSpec) -> float:
    s = shape_of(spec)
    lo, hi = outer_box(input_frame_vertices(s), s.radius)
    return float(np.min(hi - lo))


def default_gap(spec: ShapeSpec) -> float:
    """2 % of the shape's smallest outer extent."""
    return 0.02 * min_extent(spec)


# --------------------------------------------------------------------------- frames
def _container_frame(c: ContainerSpec):
    return np.asarray(c.position, float), _qmat(c.orientation)


def stacking(c: ContainerSpec, bottom: str):
    """(h, sign, a, b): stacking axis, direction away from the bottom wall (+1 or -1), cross axes."""
    axis, side = WALL_FACES[bottom]
    a, b = [k for k in range(3) if k != axis]
    return axis, -side, a, b


def _axes_matrix(axes) -> np.ndarray:
    """M with M @ e_k = the container axis holding body axis k (body z flipped if needed)."""
    M = np.zeros((3, 3))
    for k, letter in enumerate(axes):
        M[AXIS_LETTERS.index(letter), k] = 1.0
    if np.linalg.det(M) < 0:
        M[:, 2] *= -1.0
    return M


def _quat(R) -> np.ndarray:
    return shp.matrix_to_quat(R)


# --------------------------------------------------------------------------- placing
def place(fill: FillSpec, container: ContainerSpec, shape_spec: ShapeSpec, density: float,
          first_index: int) -> tuple[FillSpec, list[BodySpec]]:
    """Resolve the count and layout of `fill` and make its bodies (indices from first_index).

    Raises FillError for a fill that cannot be made."""
    shape = shape_of(shape_spec)
    mass = density * shape.volume
    if fill.type == "ordered":
        layout, sites, rots = _ordered_sites(fill, container, shape, mass)
    else:
        layout, sites, rots = _random_sites(fill, container, shape, mass)
    fill = replace(fill, count=len(sites), layout=layout, first_body=first_index)
    pos0, Rc = _container_frame(container)
    q_frame = np.asarray(shape.frame_rotation, float)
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
    del q_frame
    return fill, bodies


def _count_from_volume(fill: FillSpec, mass: float) -> int:
    return max(1, int(round(fill.bulk_density * fill.bulk_volume / mass)))


def _ordered_sites(fill, container, shape, mass):
    h, sgn, a, b = stacking(container, fill.bottom)
    L = np.asarray(container.size, float)
    gap = fill.gap
    M = _axes_matrix(fill.axes)
    lo, hi = outer_box(input_frame_vertices(shape), shape.radius)
    e_in = hi - lo
    c_in = 0.5 * (lo + hi)
    e = np.abs(M) @ e_in                       # extent along the container axes
    counts = {}
    for ax in (a, b):
        n = int(math.floor((L[ax] - gap) / (e[ax] + gap) + 1e-9))
        if n < 1:
            raise FillError("axes", f"a body that fits across the container '{container.name}' "
                            f"({AXIS_LETTERS[ax]}: inner {L[ax]:g} m, body {e[ax]:.6g} m + gap {gap:g} m)",
                            f"axes = {list(fill.axes)}")
        counts[ax] = n
    per_layer = counts[a] * counts[b]
    pitch_h = e[h] + gap
    capacity = int(math.floor((L[h] - gap) / pitch_h + 1e-9))
    if fill.count:
        count, key = fill.count, "count"
    elif fill.bulk_density is None:
        layers = max(1, int(round(fill.bulk_volume / (L[a] * L[b] * pitch_h))))
        count, key = layers * per_layer, "bulk_volume"
    else:
        count, key = _count_from_volume(fill, mass), "bulk_density"
    layers = -(-count // per_layer)
    if layers > capacity:
        raise FillError(key, f"at most {capacity * per_layer} bodies ({capacity} layers of "
                        f"{counts[a]} x {counts[b]} fit in container '{container.name}')",
                        f"{count} bodies ({layers} layers)")
    rng = np.random.default_rng(fill.seed)
    pitch = {ax: L[ax] / counts[ax] for ax in (a, b)}
    if fill.jitter > 0.0:
        # neighbours shifted towards each other keep at least the gap between them
        room = min(0.5 * (pitch[ax] - e[ax] - gap) for ax in (a, b))
        if fill.jitter > room:
            raise FillError("jitter", f"at most {max(room, 0.0):.6g} m (half the room left across the "
                            f"layers by {counts[a]} x {counts[b]} bodies and the gap {gap:g} m)",
                            f"{fill.jitter:g}")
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


@njit(cache=True)
def _rotation(q, R):
    """R of the (normalised) quaternion q = [w, x, y, z]."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    s = 2.0 / (w * w + x * x + y * y + z * z)
    R[0, 0] = 1.0 - s * (y * y + z * z)
    R[0, 1] = s * (x * y - w * z)
    R[0, 2] = s * (x * z + w * y)
    R[1, 0] = s * (x * y + w * z)
    R[1, 1] = 1.0 - s * (x * x + z * z)
    R[1, 2] = s * (y * z - w * x)
    R[2, 0] = s * (x * z - w * y)
    R[2, 1] = s * (y * z + w * x)
    R[2, 2] = 1.0 - s * (x * x + y * y)


@njit(cache=True)
def _try_site(site, layer, i, j, cands, grid, centres, rots, half, hg, room, a, b, h, reach, R):
    """Index of the first candidate orientation (quaternions cands[k]) whose box clears the
    walls (room: distances to the a-, a+, b-, b+ walls and to the bottom) and the boxes of
    the bodies already placed at the lattice sites around (grid[layer, i, j] = body index or
    -1), all boxes of half extents hg; -1 when none does.  R receives the rotation."""
    C = np.empty((3, 3))
    AC = np.empty((3, 3))
    T = np.empty(3)
    nl, na, nb = grid.shape
    for k in range(cands.shape[0]):
        _rotation(cands[k], R)
        ea = abs(R[a, 0]) * half[0] + abs(R[a, 1]) * half[1] + abs(R[a, 2]) * half[2]
        eb = abs(R[b, 0]) * half[0] + abs(R[b, 1]) * half[1] + abs(R[b, 2]) * half[2]
        eh = abs(R[h, 0]) * half[0] + abs(R[h, 1]) * half[1] + abs(R[h, 2]) * half[2]
        if ea > room[0] or ea > room[1] or eb > room[2] or eb > room[3] or eh > room[4]:
            continue
        ok = True
        for dl in range(-reach, 1):
            L_ = layer + dl
            if L_ < 0 or L_ >= nl:
                continue
            for di in range(-reach, reach + 1):
                I_ = i + di
                if I_ < 0 or I_ >= na:
                    continue
                for dj in range(-reach, reach + 1):
                    J_ = j + dj
                    if J_ < 0 or J_ >= nb:
                        continue
                    m = grid[L_, I_, J_]
                    if m < 0:
                        continue
                    if _boxes_intersect(site, R, centres[m], rots[m], hg, C, AC, T):
                        ok = False
                        break
                if not ok:
                    break
            if not ok:
                break
        if ok:
            return k
    return -1


@njit(cache=True)
def _boxes_intersect(cA, A, cB, B, hh, C, AC, T):
    """Separating-axis test of two boxes with the same half extents hh (axes as columns);
    C, AC, T: scratch arrays."""
    d2 = (cB[0] - cA[0]) ** 2 + (cB[1] - cA[1]) ** 2 + (cB[2] - cA[2]) ** 2
    if d2 > 4.0 * (hh[0] * hh[0] + hh[1] * hh[1] + hh[2] * hh[2]):
        return False
    for i in range(3):
        T[i] = A[0, i] * (cB[0] - cA[0]) + A[1, i] * (cB[1] - cA[1]) + A[2, i] * (cB[2] - cA[2])
        for j in range(3):
            C[i, j] = A[0, i] * B[0, j] + A[1, i] * B[1, j] + A[2, i] * B[2, j]
            AC[i, j] = abs(C[i, j]) + 1e-12
    for i in range(3):
        if abs(T[i]) > hh[i] + hh[0] * AC[i, 0] + hh[1] * AC[i, 1] + hh[2] * AC[i, 2]:
            return False
    for j in range(3):
        t = T[0] * C[0, j] + T[1] * C[1, j] + T[2] * C[2, j]
        if abs(t) > hh[0] * AC[0, j] + hh[1] * AC[1, j] + hh[2] * AC[2, j] + hh[j]:
            return False
    for i in range(3):
        i1 = (i + 1) % 3
        i2 = (i + 2) % 3
        for j in range(3):
            j1 = (j + 1) % 3
            j2 = (j + 2) % 3
            ra = hh[i1] * AC[i2, j] + hh[i2] * AC[i1, j]
            rb = hh[j1] * AC[i, j2] + hh[j2] * AC[i, j1]
            if abs(T[i2] * C[i1, j] - T[i1] * C[i2, j]) > ra + rb:
                return False
    return True


def _random_sites(fill, container, shape, mass):
    h, sgn, a, b = stacking(container, fill.bottom)
    L = np.asarray(container.size, float)
    gap = fill.gap
    lo, hi = outer_box(shape.vertices, shape.radius)    # principal (body) frame
    half = 0.5 * (hi - lo)
    c_body = 0.5 * (lo + hi)
    diag = 2.0 * float(np.linalg.norm(half))
    safe = diag + 2.0 * gap                     # no overlap whatever the orientations
    spacing = fill.spacing if fill.spacing is not None else safe
    count = fill.count if fill.count else _count_from_volume(fill, mass)
    n = {}
    for ax in (a, b):
        n[ax] = int(math.floor(L[ax] / spacing + 1e-9))
        if n[ax] < 1:
            raise FillError("spacing" if fill.spacing is not None else "container",
                            f"a lattice pitch that fits across container '{container.name}' "
                            f"({AXIS_LETTERS[ax]}: inner {L[ax]:g} m)", f"{spacing:.6g} m")
    pitch = {ax: L[ax] / n[ax] for ax in (a, b)}
    per_layer = n[a] * n[b]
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
        k = _try_site(site, layer, i, j, cands, grid, centres, prot, half, hg, room, a, b, h,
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


def fill_bodies(scenario, fill: FillSpec):
    return scenario.bodies[fill.first_body: fill.first_body + fill.count]


def measure_scenario_fill(scenario, fill: FillSpec) -> dict:
    """pile_measure of a fill as placed (from the scenario's bodies)."""
    spec = scenario.shapes[fill.shape]
    shape = shape_of(spec)
    mass = scenario.materials[fill.material].density * shape.volume
    bodies = fill_bodies(scenario, fill)
    pos = np.array([bd.position for bd in bodies], float).reshape(-1, 3)
    q_user = np.array([bd.orientation for bd in bodies], float).reshape(-1, 4)
    q = shp.quat_multiply(q_user, np.asarray(shape.frame_rotation, float))
    return pile_measure(fill, scenario.containers[fill.container], shape, mass, pos, q)


def fill_report(scenario) -> list[str]:
    """Lines describing every fill (for `dembox check`): layout, mass, bulk density as placed."""
    lines = []
    for f in scenario.fills:
        m = measure_scenario_fill(scenario, f)
        c = scenario.containers[f.container]
        nh, na, nb = f.layout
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
