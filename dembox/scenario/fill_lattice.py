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


def ordered_lattice(fill: FillSpec, container: ContainerSpec, shape, mass: float,
                    members: "Members | None" = None) -> OrderedLattice:
    """The lattice of an ordered fill and its count (fill.count, or from bulk_volume /
    bulk_density).  Raises FillError for a fill that does not fit its container.

    members: the fill's bodies when they differ (a mixture, sizes): the cells are sized for
    the largest extent of any of them along each axis (c_in is then shape's)."""
    h, sgn, a, b = stacking(container, fill.bottom)
    L = np.asarray(container.size, float)
    gap = fill.gap
    M = axes_matrix(fill.axes)
    lo, hi = outer_box(input_frame_vertices(shape), shape.radius)
    e_in = hi - lo
    c_in = 0.5 * (lo + hi)
    if members is not None and not members.uniform:
        blo, bhi = members.boxes("input")
        e_in = np.max(bhi - blo, axis=0)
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


def random_lattice(fill: FillSpec, container: ContainerSpec, shape, mass: float,
                   members: "Members | None" = None) -> RandomLattice:
    """The lattice of a random fill and its count (fill.count, or from bulk_volume and
    bulk_density).  Raises FillError for a pitch that does not fit across the container.

    members: the fill's bodies when they differ (a mixture, sizes): the pitch is set by the
    largest of them (half and c_body are then shape's)."""
    h, sgn, a, b = stacking(container, fill.bottom)
    L = np.asarray(container.size, float)
    gap = fill.gap
    lo, hi = outer_box(shape.vertices, shape.radius)    # principal (body) frame
    half = 0.5 * (hi - lo)
    c_body = 0.5 * (lo + hi)
    diag = 2.0 * float(np.linalg.norm(half))
    if members is not None and not members.uniform:
        blo, bhi = members.boxes("body")
        diag = 2.0 * float(np.max(np.linalg.norm(0.5 * (bhi - blo), axis=1)))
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


def lattice(fill: FillSpec, container: ContainerSpec, shape, mass: float, members=None):
    """ordered_lattice or random_lattice, by the fill's type."""
    if fill.type == "ordered":
        return ordered_lattice(fill, container, shape, mass, members)
    return random_lattice(fill, container, shape, mass, members)


# --------------------------------------------------------------------------- members
class Members(NamedTuple):
    """The bodies of a fill, drawn before they are placed (a mixture of shapes, sizes).

    Body k is shapes[kind[k]] scaled by scale[k] about the origin of its input frame
    (dembox.shapes.scaled_shape): the same mass properties as that shape built at that size."""
    shapes: tuple              # dembox.shapes.Shape of each of fill.shape_names, unscaled
    kind: np.ndarray           # (count,) int64
    scale: np.ndarray          # (count,) float64, no unit
    uniform: bool              # every body is shapes[0] at scale 1

    def boxes(self, frame: str = "body") -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) (count, 3) of every body's outer box, in its principal ("body") or input
        ("input") frame, m."""
        per = []
        for s in self.shapes:
            v = s.vertices if frame == "body" else input_frame_vertices(s)
            per.append(outer_box(v, s.radius))
        lo = np.array([p[0] for p in per])[self.kind] * self.scale[:, None]
        hi = np.array([p[1] for p in per])[self.kind] * self.scale[:, None]
        return lo, hi

    def volumes(self) -> np.ndarray:
        """(count,) m3, the volume of every body."""
        return np.array([s.volume for s in self.shapes])[self.kind] * self.scale ** 3


def equivalent_diameters(shapes) -> np.ndarray:
    """The volume-equivalent sphere diameter of each shape, m."""
    return np.array([(6.0 * s.volume / math.pi) ** (1.0 / 3.0) for s in shapes])


def count_fractions(fill: FillSpec, shapes) -> np.ndarray:
    """The fraction of the bodies of each shape (by count): fill.fractions as given (by
    count), or turned from volume fractions (by the mean volume of a body of each shape: the
    same for all with a size law of the equivalent diameter, the shape's volume without)."""
    n = len(shapes)
    f = np.asarray(fill.fractions if fill.fractions else [1.0 / n] * n, float)
    if fill.fractions_by == "volume" and fill.sizes is None:
        f = f / np.array([s.volume for s in shapes])
    return f / f.sum()


def mean_volume(fill: FillSpec, shapes) -> float:
    """The expected volume of one body of the fill, m3."""
    if fill.sizes is not None:
        return math.pi / 6.0 * fill.sizes.mean_cube()
    return float(np.dot(count_fractions(fill, shapes), [s.volume for s in shapes]))


def draw_members(fill: FillSpec, shapes, count: int) -> Members:
    """The `count` bodies of the fill: the number of each shape by largest remainder of its
    count fraction (so that the fractions are met within one body), in an order drawn from
    the fill's seed; each body's size from the fill's size law (its equivalent diameter)."""
    n = len(shapes)
    if n == 1 and fill.sizes is None:
        return Members(tuple(shapes), np.zeros(count, np.int64), np.ones(count), True)
    rng = np.random.default_rng([fill.seed, 2])           # its own stream: placing draws from seed
    f = count_fractions(fill, shapes)
    exact = f * count
    per = np.floor(exact).astype(np.int64)
    left = count - int(per.sum())
    order = np.argsort(-(exact - per), kind="stable")
    per[order[:left]] += 1
    kind = rng.permutation(np.repeat(np.arange(n, dtype=np.int64), per))
    scale = np.ones(count)
    if fill.sizes is not None:
        d = fill.sizes.sample(rng, count)
        scale = d / equivalent_diameters(shapes)[kind]
    return Members(tuple(shapes), kind, scale, False)


def fill_members(fill: FillSpec, container: ContainerSpec, shape_specs, density: float) -> Members:
    """The fill's bodies, drawn (draw_members) for the count it resolves to: fill.count, the
    bulk mass over the mean mass of a body, or (an ordered fill of one shape given by
    bulk_volume alone) as many layers as fill the volume.  Raises FillError for a fill that
    does not fit its container."""
    shapes = [shape_of(sp) for sp in shape_specs]
    mass = density * mean_volume(fill, shapes)
    if fill.count:
        count = fill.count
    elif fill.bulk_density is not None:
        count = count_from_volume(fill, mass)
    else:
        count = None
    if count is None:
        count = lattice(fill, container, shapes[0], mass).count
    members = draw_members(fill, shapes, count)
    lattice(fill, container, shapes[0], mass, members)        # refuses a fill that does not fit
    return members


def resolve_count(fill: FillSpec, container: ContainerSpec, shape_spec, density: float) -> int:
    """The number of bodies the fill makes (as the placement will make them).  Raises
    FillError for a fill that does not fit its container.  shape_spec: the ShapeSpec of
    each of fill.shape_names (or the one ShapeSpec of a fill of one shape)."""
    specs = shape_spec if isinstance(shape_spec, (list, tuple)) else [shape_spec]
    return len(fill_members(fill, container, specs, density).kind)
