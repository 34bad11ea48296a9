"""The lattice of a fill ([[fills]]): its sites, its count, and the refusal of a fill
that cannot be made on it.

Pure arithmetic on the fill's table, its container and its shape (numpy and
dembox.shapes only).  The parser resolves a fill's count with it (and refuses a fill
that does not fit its container); dembox.fills places the bodies on the same lattice
when the model is built.  See dembox/fills.py for the two kinds of fills.
"""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .. import shapes as shp
from .model import WALL_FACES, ContainerSpec, FillSpec, ShapeSpec

AXIS_LETTERS = ("x", "y", "z")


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
def stacking(c: ContainerSpec, bottom: str):
    """(h, sign, a, b): stacking axis, direction away from the bottom wall (+1 or -1), cross axes."""
    axis, side = WALL_FACES[bottom]
    a, b = [k for k in range(3) if k != axis]
    return axis, -side, a, b


def axes_matrix(axes) -> np.ndarray:
    """M with M @ e_k = the container axis holding body axis k (body z flipped if needed)."""
    M = np.zeros((3, 3))
    for k, letter in enumerate(axes):
        M[AXIS_LETTERS.index(letter), k] = 1.0
    if np.linalg.det(M) < 0:
        M[:, 2] *= -1.0
    return M


def count_from_volume(fill: FillSpec, mass: float) -> int:
    return max(1, int(round(fill.bulk_density * fill.bulk_volume / mass)))


# --------------------------------------------------------------------------- lattices
class OrderedLattice(NamedTuple):
    """Rows and layers of an ordered fill (lengths m, in the container frame)."""
    h: int                  # stacking axis
    sgn: int                # direction away from the bottom wall (+1 or -1)
    a: int                  # cross axes
    b: int
    L: np.ndarray           # m, inner size of the container
    M: np.ndarray           # body axes -> container axes
    e: np.ndarray           # m, the body's outer extent along the container axes
    c_in: np.ndarray        # m, centre of the body's outer box in the input frame
    counts: dict            # bodies across axis a and axis b
    per_layer: int
    pitch_h: float          # m, layer pitch
    pitch: dict             # m, row pitch across axis a and axis b
    count: int              # bodies made
    layers: int             # layers they fill


def ordered_lattice(fill: FillSpec, container: ContainerSpec, shape, mass: float) -> OrderedLattice:
    """The lattice of an ordered fill and its count (fill.count, or from bulk_volume /
    bulk_density).  Raises FillError for a fill that does not fit its container."""
    h, sgn, a, b = stacking(container, fill.bottom)
    L = np.asarray(container.size, float)
    gap = fill.gap
    M = axes_matrix(fill.axes)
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
        count, key = count_from_volume(fill, mass), "bulk_density"
    layers = -(-count // per_layer)
    if layers > capacity:
        raise FillError(key, f"at most {capacity * per_layer} bodies ({capacity} layers of "
                        f"{counts[a]} x {counts[b]} fit in container '{container.name}')",
                        f"{count} bodies ({layers} layers)")
    pitch = {ax: L[ax] / counts[ax] for ax in (a, b)}
    if fill.jitter > 0.0:
        # neighbours shifted towards each other keep at least the gap between them
        room = min(0.5 * (pitch[ax] - e[ax] - gap) for ax in (a, b))
        if fill.jitter > room:
            raise FillError("jitter", f"at most {max(room, 0.0):.6g} m (half the room left across the "
                            f"layers by {counts[a]} x {counts[b]} bodies and the gap {gap:g} m)",
                            f"{fill.jitter:g}")
    return OrderedLattice(h=h, sgn=sgn, a=a, b=b, L=L, M=M, e=e, c_in=c_in, counts=counts,
                          per_layer=per_layer, pitch_h=pitch_h, pitch=pitch, count=count, layers=layers)


class RandomLattice(NamedTuple):
    """The loose lattice of a random fill (lengths m, in the container frame)."""
    h: int                  # stacking axis
    sgn: int                # direction away from the bottom wall (+1 or -1)
    a: int                  # cross axes
    b: int
    L: np.ndarray           # m, inner size of the container
    half: np.ndarray        # m, half extents of the body's outer box (principal frame)
    c_body: np.ndarray      # m, centre of that box (principal frame)
    diag: float             # m, its diagonal
    safe: float             # m, the pitch at which no orientations can overlap
    spacing: float          # m, the lattice pitch along the stacking axis
    n: dict                 # sites across axis a and axis b
    pitch: dict             # m, site pitch across axis a and axis b
    per_layer: int
    count: int              # bodies made


def random_lattice(fill: FillSpec, container: ContainerSpec, shape, mass: float) -> RandomLattice:
    """The lattice of a random fill and its count (fill.count, or from bulk_volume and
    bulk_density).  Raises FillError for a pitch that does not fit across the container."""
    h, sgn, a, b = stacking(container, fill.bottom)
    L = np.asarray(container.size, float)
    gap = fill.gap
    lo, hi = outer_box(shape.vertices, shape.radius)    # principal (body) frame
    half = 0.5 * (hi - lo)
    c_body = 0.5 * (lo + hi)
    diag = 2.0 * float(np.linalg.norm(half))
    safe = diag + 2.0 * gap                     # no overlap whatever the orientations
    spacing = fill.spacing if fill.spacing is not None else safe
    count = fill.count if fill.count else count_from_volume(fill, mass)
    n = {}
    for ax in (a, b):
        n[ax] = int(math.floor(L[ax] / spacing + 1e-9))
        if n[ax] < 1:
            raise FillError("spacing" if fill.spacing is not None else "container",
                            f"a lattice pitch that fits across container '{container.name}' "
                            f"({AXIS_LETTERS[ax]}: inner {L[ax]:g} m)", f"{spacing:.6g} m")
    pitch = {ax: L[ax] / n[ax] for ax in (a, b)}
    per_layer = n[a] * n[b]
    return RandomLattice(h=h, sgn=sgn, a=a, b=b, L=L, half=half, c_body=c_body, diag=diag, safe=safe,
                         spacing=spacing, n=n, pitch=pitch, per_layer=per_layer, count=count)


def lattice(fill: FillSpec, container: ContainerSpec, shape, mass: float):
    """ordered_lattice or random_lattice, by the fill's type."""
    if fill.type == "ordered":
        return ordered_lattice(fill, container, shape, mass)
    return random_lattice(fill, container, shape, mass)


def resolve_count(fill: FillSpec, container: ContainerSpec, shape_spec: ShapeSpec, density: float) -> int:
    """The number of bodies the fill makes (as the placement will make them).  Raises
    FillError for a fill that does not fit its container."""
    shape = shape_of(shape_spec)
    return lattice(fill, container, shape, density * shape.volume).count
