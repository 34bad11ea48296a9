"""A jointed rock mass: a box-shaped region cut into convex blocks by joint sets.

Every joint is a fully persistent plane; a joint set is a family of parallel planes with
a given orientation and spacing.  Cutting the region by all the joints of all the sets
gives the cells of a plane arrangement: convex polyhedra that fill the region with no
gap and no overlap.  ``cut_region`` returns them exactly (plane cuts of convex
polyhedra, not a mesh approximation); ``cell_core`` erodes a cell by the sweeping
radius of a spheropolyhedron so that neighbouring blocks touch along their shared
joint faces with no gap and no overlap.

Conventions (docs/jointed_draft.md)
-----------------------------------
* world frame: x = east, y = up, z = south (north is -z);
* a set given by dip (degrees from horizontal, 0..90) and dip direction (azimuth of the
  dip line, degrees clockwise from north, 0..360) has the upward unit normal
  ``n = (sin(dip) sin(dipdir), cos(dip), -sin(dip) cos(dipdir))``; a set may give
  ``normal`` (world frame, used as given, not flipped) instead;
* the planes of a set are ``n . x = n . c + offset + k * spacing`` (``c`` the region
  centre, ``k`` any integer); the offset is taken modulo the spacing;
  ``random_offset`` adds a value drawn uniform in [0, spacing); ``scatter`` makes each
  successive spacing ``spacing * (1 + u)``, ``u`` uniform in [-scatter, scatter]
  (planes drawn upward along ``n`` from the base plane first, then downward);
* random numbers: set ``i`` draws from ``np.random.default_rng(SeedSequence(seed).spawn(
  len(sets))[i])``, so one set's draws do not depend on the other sets.

Pure numpy / scipy.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np

from ..errors import PartError
from scipy.spatial import ConvexHull, HalfspaceIntersection

from . import polytope

__all__ = [
    "JointError",
    "JointSet",
    "Cell",
    "JointedMass",
    "validate_sets",
    "cut_region",
    "cell_core",
    "REL_TOL",
    "MIN_ANGLE_DEG",
    "DEFAULT_MIN_VOLUME_FRACTION",
    "MAX_CELLS",
]

#: signed distances below REL_TOL * (largest side of the region) count as zero
REL_TOL = 1e-9
#: two sets whose normals are closer than this angle (degrees) are parallel
MIN_ANGLE_DEG = 1.0
#: default min_volume: this fraction of the median cell volume
DEFAULT_MIN_VOLUME_FRACTION = 0.02
#: a region cut into more cells than this is refused (JointError on the finest set's spacing)
MAX_CELLS = 200_000
#: a cell keeps a core when radius < inradius * (1 - CORE_MARGIN) (as polytope.erode)
CORE_MARGIN = 1e-6


# --------------------------------------------------------------------------- errors
class JointError(PartError):
    """A joint set or region that cannot be cut.

    ``key`` is relative to the fill table (``joints[1].spacing``, ``region.size``,
    ``min_volume`` ...); ``str(e) == f"{key}: expected {expected}, found {found}"``.
    """

    KEY_IN_MESSAGE = True


# --------------------------------------------------------------------------- data
@dataclass(frozen=True)
class JointSet:
    """One joint set: parallel, fully persistent planes ``spacing`` m apart.

    Give either ``dip_deg`` and ``dip_direction_deg`` or ``normal`` (world frame)."""

    spacing: float
    dip_deg: float | None = None
    dip_direction_deg: float | None = None
    normal: tuple[float, float, float] | None = None
    offset: float = 0.0
    random_offset: bool = False
    scatter: float = 0.0

    def unit_normal(self) -> np.ndarray:
        """The set's unit normal in the world frame: ``normal`` normalised when given,
        else the upward normal of the dip / dip direction."""
        if self.normal is not None:
            n = np.asarray(self.normal, float).reshape(3)
            return n / np.linalg.norm(n)
        dip = math.radians(float(self.dip_deg))
        dd = math.radians(float(self.dip_direction_deg))
        return np.array([math.sin(dip) * math.sin(dd), math.cos(dip), -math.sin(dip) * math.cos(dd)])


@dataclass(frozen=True, eq=False)
class Cell:
    """A convex block of the jointed mass (world frame, m).

    ``faces[k]`` lists the indices (into ``vertices``) of the corners of the face in
    plane k (``normals[k] @ x == offsets[k]``), counter-clockwise seen from outside."""

    vertices: np.ndarray    # (n, 3) the corners of the convex cell (each once)
    normals: np.ndarray     # (m, 3) outward unit normals of its face planes
    offsets: np.ndarray     # (m,) the cell is {x : normals @ x <= offsets}
    volume: float           # m3, exact (divergence theorem on its faces)
    centroid: np.ndarray    # (3,) m
    faces: tuple[tuple[int, ...], ...] = ()


@dataclass(frozen=True, eq=False)
class JointedMass:
    """The blocks of a cut region.

    ``cells`` are sorted by centroid height y (lowest first), then x, then z, each
    rounded to 1e-6 of the region's largest side (so that the cells of one layer of an
    orthogonal mass sort by x then z)."""

    cells: tuple[Cell, ...]
    dropped: int                     # cells dropped as slivers (volume < min_volume, or inradius <= radius)
    dropped_volume: float            # m3
    region_volume: float             # m3
    planes_per_set: tuple[int, ...]  # joints of each set that cross the region
    min_volume: float = 0.0          # m3, the threshold used (the default resolved)


# --------------------------------------------------------------------------- validation
def _is_real(x) -> bool:
    return isinstance(x, numbers.Real) and not isinstance(x, bool)


def _fmt(x) -> str:
    if isinstance(x, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_fmt(v) for v in np.asarray(x, dtype=object).ravel()) + "]"
    if _is_real(x):
        return f"{float(x):.6g}"
    return repr(x)


def _real(x, key: str, expected: str) -> float:
    if not _is_real(x):
        raise JointError(expected, f"{type(x).__name__} {x!r}", key)
    v = float(x)
    if not math.isfinite(v):
        raise JointError(expected, _fmt(v), key)
    return v


def _vec3(x, key: str, expected: str) -> np.ndarray:
    try:
        items = list(x)
    except TypeError:
        raise JointError(expected, f"{type(x).__name__} {x!r}", key) from None
    if len(items) != 3 or not all(_is_real(v) for v in items):
        raise JointError(expected, _fmt(items) if all(_is_real(v) for v in items) else repr(items), key)
    v = np.array([float(t) for t in items])
    if not np.all(np.isfinite(v)):
        raise JointError(expected, _fmt(v), key)
    return v


def _check_size(size) -> np.ndarray:
    s = _vec3(size, "region.size", "3 finite positive numbers (m)")
    if not np.all(s > 0.0):
        raise JointError("3 finite positive numbers (m)", _fmt(s), "region.size")
    return s


def _check_rotation(rotation) -> np.ndarray:
    if rotation is None:
        return np.eye(3)
    try:
        R = np.asarray(rotation, float)
    except (TypeError, ValueError):
        raise JointError("a 3 x 3 rotation matrix", repr(rotation), "region.rotation") from None
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise JointError("a 3 x 3 rotation matrix", f"an array of shape {R.shape}" if R.shape != (3, 3)
                         else "non-finite entries", "region.rotation")
    err = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if err > 1e-6 or np.linalg.det(R) <= 0.0:
        raise JointError("a proper rotation matrix (orthonormal, determinant +1)",
                         f"|R^T R - I| = {err:.3g}, det = {np.linalg.det(R):.6g}", "region.rotation")
    return R


def _set_normal(s: JointSet, i: int) -> tuple[np.ndarray, str]:
    """(unit normal, key of the orientation) of a set, its orientation fields checked."""
    k = f"joints[{i}]"
    has_dip = s.dip_deg is not None or s.dip_direction_deg is not None
    if s.normal is not None:
        if has_dip:
            raise JointError("either normal or dip and dip_direction", "both", f"{k}.normal")
        n = _vec3(s.normal, f"{k}.normal", "3 finite numbers (a world-frame normal)")
        L = float(np.linalg.norm(n))
        if not L > 0.0:
            raise JointError("a non-zero normal", _fmt(n), f"{k}.normal")
        return n / L, f"{k}.normal"
    if s.dip_deg is None:
        raise JointError("a dip (degrees from horizontal, 0 to 90) or a normal", "neither", f"{k}.dip")
    dip = _real(s.dip_deg, f"{k}.dip", "a dip in degrees from horizontal, 0 to 90")
    if not 0.0 <= dip <= 90.0:
        raise JointError("a dip in degrees from horizontal, 0 to 90", _fmt(dip), f"{k}.dip")
    if s.dip_direction_deg is None:
        raise JointError("a dip direction (degrees clockwise from north, 0 to 360) with the dip",
                         "none", f"{k}.dip_direction")
    dd = _real(s.dip_direction_deg, f"{k}.dip_direction",
               "a dip direction in degrees clockwise from north, 0 to 360 (360 excluded)")
    if not 0.0 <= dd < 360.0:
        raise JointError("a dip direction in degrees clockwise from north, 0 to 360 (360 excluded)",
                         _fmt(dd), f"{k}.dip_direction")
    return s.unit_normal(), f"{k}.dip"


def _extent_along(n: np.ndarray, R: np.ndarray, size: np.ndarray) -> float:
    """Width (m) of the box of sides `size` (axes the columns of R) along the unit vector n."""
    return float(np.sum(np.abs(n @ R) * size))


def validate_sets(sets: list[JointSet], size, rotation=None) -> None:
    """Raise JointError for a region size or joint sets that cannot be cut.

    `rotation` (box frame -> world, default identity) only serves the spacing check
    (the region's extent along each set's normal)."""
    sz = _check_size(size)
    R = _check_rotation(rotation)
    if isinstance(sets, (str, bytes)) or not hasattr(sets, "__len__"):
        raise JointError("a list of joint sets", repr(sets), "joints")
    normals: list[np.ndarray] = []
    for i, s in enumerate(sets):
        k = f"joints[{i}]"
        if not isinstance(s, JointSet):
            raise JointError("a joint set", f"{type(s).__name__}", k)
        n, _ = _set_normal(s, i)
        sp = _real(s.spacing, f"{k}.spacing", "a spacing > 0 (m)")
        if not sp > 0.0:
            raise JointError("a spacing > 0 (m)", _fmt(sp), f"{k}.spacing")
        ext = _extent_along(n, R, sz)
        if sp > ext:
            raise JointError(f"a spacing at most the region's extent along the set's normal "
                             f"({ext:.6g} m; a larger spacing cuts nothing)", f"{sp:.6g} m", f"{k}.spacing")
        _real(s.offset, f"{k}.offset", "a finite offset (m)")
        if not isinstance(s.random_offset, (bool, np.bool_)):
            raise JointError("true or false", repr(s.random_offset), f"{k}.random_offset")
        sc = _real(s.scatter, f"{k}.scatter", "a scatter in [0, 0.5)")
        if not 0.0 <= sc < 0.5:
            raise JointError("a scatter in [0, 0.5)", _fmt(sc), f"{k}.scatter")
        normals.append(n)
    for j in range(len(sets)):
        for i in range(j):
            c = min(1.0, abs(float(normals[i] @ normals[j])))
            ang = math.degrees(math.acos(c))
            if ang < MIN_ANGLE_DEG:
                _, key = _set_normal(sets[j], j)
                raise JointError(f"a set not parallel to joints[{i}] (normals at least "
                                 f"{MIN_ANGLE_DEG:g} degree apart)",
                                 f"joints[{j}] at {ang:.3g} degrees from joints[{i}]", key)


# --------------------------------------------------------------------------- cutting
class _Planes:
    """All the planes of a cut: id -> (unit normal, offset); a face refers to a plane
    by (id, sign) with normal sign * N[id] and offset sign * D[id]."""

    def __init__(self):
        self.N: list[np.ndarray] = []
        self.D: list[float] = []

    def add(self, n: np.ndarray, d: float) -> int:
        self.N.append(np.asarray(n, float))
        self.D.append(float(d))
        return len(self.N) - 1

    def get(self, key: tuple[int, int]) -> tuple[np.ndarray, float]:
        pid, sg = key
        return (self.N[pid] if sg > 0 else -self.N[pid]), (self.D[pid] if sg > 0 else -self.D[pid])


def _signed(V: np.ndarray, n: np.ndarray, d: float) -> np.ndarray:
    # element-wise (no BLAS) so that a vertex shared by two cells gets the same value
    return V[:, 0] * n[0] + V[:, 1] * n[1] + V[:, 2] * n[2] - d


def _edge_point(Va: np.ndarray, Vb: np.ndarray, sa: float, sb: float) -> np.ndarray:
    """Where the edge crosses the plane; endpoints in a canonical (lexicographic) order
    so that two cells sharing the edge get the same bits."""
    if tuple(Vb) < tuple(Va):
        Va, Vb, sa, sb = Vb, Va, sb, sa
    t = sa / (sa - sb)
    return Va + t * (Vb - Va)


def _chain(pairs: dict[int, int]) -> list[int] | None:
    """The loop through next-pointers `pairs` (None unless one simple loop covers all)."""
    if len(pairs) < 3:
        return None
    start = min(pairs)
    loop = [start]
    cur = pairs[start]
    while cur != start:
        if cur not in pairs or len(loop) > len(pairs):
            return None
        loop.append(cur)
        cur = pairs[cur]
    return loop if len(loop) == len(pairs) else None


def _compact(V: np.ndarray, faces: list) -> tuple[np.ndarray, list]:
    used = sorted({i for _, loop in faces for i in loop})
    remap = {old: new for new, old in enumerate(used)}
    return V[used], [(key, [remap[i] for i in loop]) for key, loop in faces]


def _split(V, faces, n, d, cut_id, tol, stats):
    """Split the cell (V, faces) by the plane n . x = d (plane id cut_id).

    Returns None when the plane does not cross the cell (all vertices within tol on one
    side), else ((V_neg, faces_neg), (V_pos, faces_pos)): the part with n . x <= d and
    the part with n . x >= d."""
    s = _signed(V, n, d)
    cls = np.where(s > tol, 1, np.where(s < -tol, -1, 0))
    if not (cls > 0).any() or not (cls < 0).any():
        return None
    c = cls.tolist()
    sl = s.tolist()
    nv = len(V)
    new_pts: list[np.ndarray] = []
    edge_new: dict[tuple[int, int], int] = {}
    neg_faces, pos_faces = [], []
    for key, loop in faces:
        m = len(loop)
        neg, pos = [], []
        for k in range(m):
            i = loop[k]
            j = loop[k + 1] if k + 1 < m else loop[0]
            ci, cj = c[i], c[j]
            if ci <= 0:
                neg.append(i)
            if ci >= 0:
                pos.append(i)
            if ci * cj < 0:
                e = (i, j) if i < j else (j, i)
                idx = edge_new.get(e)
                if idx is None:
                    idx = nv + len(new_pts)
                    edge_new[e] = idx
                    new_pts.append(_edge_point(V[i], V[j], sl[i], sl[j]))
                neg.append(idx)
                pos.append(idx)
        if len(neg) >= 3:
            neg_faces.append((key, neg))
        if len(pos) >= 3:
            pos_faces.append((key, pos))
    W = np.vstack([V, np.array(new_pts)]) if new_pts else V
    on = [ci == 0 for ci in c] + [True] * len(new_pts)

    # the cap: the edges of the negative part that lie in the cut plane, reversed
    nxt: dict[int, int] = {}
    ok = True
    for _, loop in neg_faces:
        m = len(loop)
        for k in range(m):
            a = loop[k]
            b = loop[k + 1] if k + 1 < m else loop[0]
            if on[a] and on[b]:
                if b in nxt:
                    ok = False
                nxt[b] = a
    cap = _chain(nxt) if ok else None
    if cap is None:
        stats["fallback"] = stats.get("fallback", 0) + 1
        return "fallback"
    # the chained loop runs against the negative part's face edges, hence counter-
    # clockwise seen from outside it (outward normal +n): a consistently oriented surface
    neg_faces.append(((cut_id, 1), cap))
    pos_faces.append(((cut_id, -1), [cap[0]] + cap[:0:-1]))   # same triangles, reversed
    return _compact(W, neg_faces), _compact(W, pos_faces)


def _order_face(P: np.ndarray, idx: np.ndarray, n: np.ndarray) -> list[int]:
    """Indices idx of the points P[idx] (one convex face, outward normal n) in
    counter-clockwise order seen from outside."""
    u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(n, u)
    Q = P[idx] - P[idx].mean(axis=0)
    ang = np.arctan2(Q @ w, Q @ u)
    return [int(i) for i in idx[np.argsort(ang, kind="stable")]]


def _cell_from_planes(keys, planes: _Planes, tol: float):
    """(V, faces) of {x : the planes `keys`} by half-space intersection (the slow,
    general path: the box, and cuts too degenerate for the edge walk)."""
    N = np.array([planes.get(k)[0] for k in keys])
    D = np.array([planes.get(k)[1] for k in keys])
    try:
        V = polytope.vertices_of(N, D)
    except Exception:           # PolytopeError, QhullError: an empty or flat part
        return None
    faces = []
    for key, n, dk in zip(keys, N, D):
        idx = np.flatnonzero(np.abs(V @ n - dk) <= 10.0 * tol)
        if len(idx) >= 3:
            faces.append((key, _order_face(V, idx, n)))
    return _compact(V, faces)


def _cross(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    return np.stack([A[:, 1] * B[:, 2] - A[:, 2] * B[:, 1],
                     A[:, 2] * B[:, 0] - A[:, 0] * B[:, 2],
                     A[:, 0] * B[:, 1] - A[:, 1] * B[:, 0]], axis=1)


def _volumes(cells) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Volumes (m3), centroids (m) and surface areas (m2) of closed polyhedral surfaces
    (V, faces): fan triangulation of each face loop about a point of the cell (its
    vertex mean), divergence theorem; all the cells at once."""
    n = len(cells)
    base = np.zeros(n + 1, np.int64)
    cid, t0, t1, t2 = [], [], [], []
    for c, (V, faces) in enumerate(cells):
        b = int(base[c])
        base[c + 1] = b + len(V)
        cnt = 0
        for _, loop in faces:
            a = loop[0] + b
            for k in range(1, len(loop) - 1):
                t0.append(a)
                t1.append(loop[k] + b)
                t2.append(loop[k + 1] + b)
            cnt += len(loop) - 2
        cid.extend([c] * cnt)
    X = np.concatenate([V for V, _ in cells])
    cv = np.repeat(np.arange(n), np.diff(base))
    O = np.stack([np.bincount(cv, X[:, j], minlength=n) for j in range(3)], axis=1)
    O /= np.diff(base)[:, None]
    cid = np.asarray(cid, np.int64)
    Oc = O[cid]
    A = X[t0] - Oc
    B = X[t1] - Oc
    C = X[t2] - Oc
    v6 = np.einsum("ij,ij->i", A, _cross(B, C))
    vol6 = np.bincount(cid, v6, minlength=n)
    S = A + B + C
    m = np.stack([np.bincount(cid, v6 * S[:, j], minlength=n) for j in range(3)], axis=1)
    Xa = _cross(B - A, C - A)
    area = 0.5 * np.bincount(cid, np.sqrt(np.einsum("ij,ij->i", Xa, Xa)), minlength=n)
    good = vol6 > 0.0
    cen = O.copy()
    cen[good] += m[good] / (4.0 * vol6[good, None])
    return vol6 / 6.0, cen, area


def _frozen(a) -> np.ndarray:
    a = np.array(a, float)
    a.setflags(write=False)
    return a


def _set_planes(s: JointSet, n: np.ndarray, c0: float, ext: float, tol: float,
                rng: np.random.Generator) -> list[float]:
    """Offsets (along n) of the joints of set s that cross the region, ascending;
    c0 = n . (region centre), ext = the region's width along n."""
    sp = float(s.spacing)
    lo, hi = c0 - 0.5 * ext, c0 + 0.5 * ext
    base = float(s.offset) % sp
    if s.random_offset:
        base = (base + rng.uniform(0.0, sp)) % sp
    p0 = c0 + base
    if s.scatter > 0.0:
        sc = float(s.scatter)
        ps = []
        p = p0
        while p < hi:
            ps.append(p)
            p += sp * (1.0 + rng.uniform(-sc, sc))
        p = p0
        while True:
            p -= sp * (1.0 + rng.uniform(-sc, sc))
            if p <= lo:
                break
            ps.append(p)
    else:
        k0 = math.floor((lo - p0) / sp)
        k1 = math.ceil((hi - p0) / sp)
        ps = [p0 + k * sp for k in range(k0, k1 + 1)]
    return sorted(p for p in ps if lo + tol < p < hi - tol)


def _inradius_keeps(N: np.ndarray, D: np.ndarray, centroid: np.ndarray, volume: float,
                    area: float, radius: float) -> bool:
    """Whether the cell's inradius r_in satisfies radius < r_in * (1 - CORE_MARGIN)."""
    f = 1.0 - CORE_MARGIN
    lower = float(np.min(D - N @ centroid))            # a ball about the centroid fits
    if lower * f > radius:
        return True
    upper = 3.0 * volume / area if area > 0.0 else 0.0  # V >= r_in * A / 3
    if upper * f <= radius:
        return False
    _, r_in = polytope.inscribed_ball(N, D)
    return r_in * f > radius


def cut_region(centre, rotation, size, sets, seed, radius: float = 0.0,
               min_volume: float | None = None) -> JointedMass:
    """Cut the box region (centre (3,) m, rotation box frame -> world, inner size (3,) m)
    by the joints of `sets`; keep the cells with a core for `radius`.

    The cells are exact (plane cuts of convex polyhedra).  A cell is dropped (counted in
    ``dropped`` / ``dropped_volume``) when its volume is below `min_volume` (default:
    DEFAULT_MIN_VOLUME_FRACTION = 0.02 times the median volume of all the cells) or when
    its inradius is not above `radius` (``radius >= inradius * (1 - 1e-6)``: no core).
    `seed` (int >= 0) drives random_offset and scatter; the same seed gives bit-identical
    cells.  Raises JointError."""
    c = _vec3(centre, "region.centre", "3 finite numbers (m)")
    R = _check_rotation(rotation)
    sz = _check_size(size)
    validate_sets(sets, sz, R)
    r = _real(radius, "radius", "a radius >= 0 (m)")
    if r < 0.0:
        raise JointError("a radius >= 0 (m)", _fmt(r), "radius")
    if min_volume is not None:
        mv = _real(min_volume, "min_volume", "a volume >= 0 (m3)")
        if mv < 0.0:
            raise JointError("a volume >= 0 (m3)", _fmt(mv), "min_volume")
    if not (isinstance(seed, (numbers.Integral, np.integer)) and not isinstance(seed, bool)) or seed < 0:
        raise JointError("an integer seed >= 0", repr(seed), "seed")

    L = float(np.max(sz))
    tol = REL_TOL * L
    planes = _Planes()
    # the box: 6 planes, 8 corners, faces counter-clockwise from outside
    keys = []
    for j in range(3):
        a = R[:, j]
        keys.append((planes.add(a, float(a @ c) + 0.5 * sz[j]), 1))
        keys.append((planes.add(-a, float(-a @ c) + 0.5 * sz[j]), 1))
    h = 0.5 * sz
    corners = np.array([[(2 * ((k >> 2) & 1) - 1) * h[0], (2 * ((k >> 1) & 1) - 1) * h[1],
                         (2 * (k & 1) - 1) * h[2]] for k in range(8)])
    V0 = c + corners @ R.T
    # vertex index = 4*(x>0) + 2*(y>0) + (z>0); loops CCW seen from outside
    loops = {(0, 1): [4, 6, 7, 5], (1, 1): [0, 1, 3, 2], (2, 1): [2, 3, 7, 6],
             (3, 1): [0, 4, 5, 1], (4, 1): [1, 5, 7, 3], (5, 1): [0, 2, 6, 4]}
    cells = [(V0, [(k, loops[k]) for k in keys])]

    seqs = np.random.SeedSequence(int(seed)).spawn(len(sets))
    planes_per_set = []
    stats: dict[str, int] = {}
    for i, s in enumerate(sets):
        n, _ = _set_normal(s, i)
        rng = np.random.default_rng(seqs[i])
        ps = _set_planes(s, n, float(n @ c), _extent_along(n, R, sz), tol, rng)
        planes_per_set.append(len(ps))
        if not ps:
            continue
        pids = [planes.add(n, p) for p in ps]
        P = np.array(ps)
        out = []
        for V, faces in cells:
            proj = _signed(V, n, 0.0)
            k0 = int(np.searchsorted(P, float(proj.min()) + tol, side="right"))
            k1 = int(np.searchsorted(P, float(proj.max()) - tol, side="left"))
            cur = (V, faces)
            for k in range(k0, k1):
                res = _split(cur[0], cur[1], n, ps[k], pids[k], tol, stats)
                if res is None:
                    continue
                if res == "fallback":
                    fkeys = [key for key, _ in cur[1]]
                    lo_c = _cell_from_planes(fkeys + [(pids[k], 1)], planes, tol)
                    hi_c = _cell_from_planes(fkeys + [(pids[k], -1)], planes, tol)
                    if lo_c is None or hi_c is None:
                        continue
                    res = (lo_c, hi_c)
                out.append(res[0])
                cur = res[1]
            out.append(cur)
            if len(out) > MAX_CELLS:
                raise JointError(f"joint sets that cut the region into at most {MAX_CELLS} blocks",
                                 f"more than {MAX_CELLS} blocks after joints[{i}]", f"joints[{i}].spacing")
        cells = out

    # build the cells, drop the slivers
    vols, cens, areas = _volumes(cells)
    if min_volume is None:
        mv = DEFAULT_MIN_VOLUME_FRACTION * float(np.median(vols))
    kept: list[Cell] = []
    dropped = 0
    dropped_volume = 0.0
    for (V, faces), vol, cen, area in zip(cells, vols.tolist(), cens, areas.tolist()):
        NN = np.array([planes.get(k)[0] for k, _ in faces])
        DD = np.array([planes.get(k)[1] for k, _ in faces])
        keep = vol >= mv and vol > 0.0
        if keep:
            keep = _inradius_keeps(NN, DD, cen, vol, area, r)
        if not keep:
            dropped += 1
            dropped_volume += max(vol, 0.0)
            continue
        kept.append(Cell(vertices=_frozen(V), normals=_frozen(NN), offsets=_frozen(DD),
                         volume=float(vol), centroid=_frozen(cen),
                         faces=tuple(tuple(int(t) for t in loop) for _, loop in faces)))
    if kept:
        q = 1e-6 * L
        C = np.array([cl.centroid for cl in kept])
        K = np.round(C / q).astype(np.int64)
        order = np.lexsort((K[:, 2], K[:, 0], K[:, 1]))
        kept = [kept[int(t)] for t in order]
    return JointedMass(cells=tuple(kept), dropped=dropped, dropped_volume=float(dropped_volume),
                       region_volume=float(np.prod(sz)), planes_per_set=tuple(planes_per_set),
                       min_volume=float(mv))


def cell_core(cell: Cell, radius: float) -> np.ndarray:
    """Core vertices of the spheropolyhedron of sweeping radius `radius` whose flat faces
    lie in the cell's face planes: every face plane moved inward by `radius`
    (``polytope.vertices_of(normals, offsets - radius)``).  Core (+) ball(radius) lies
    inside the cell, its flat faces in the cell's face planes, so that two neighbouring
    blocks touch along their shared joint face with no gap and no overlap.

    Raises JointError (key ``radius``) when the radius is negative or not below the
    cell's inradius."""
    r = _real(radius, "radius", "a radius >= 0 (m)")
    if r < 0.0:
        raise JointError("a radius >= 0 (m)", _fmt(r), "radius")
    N = np.asarray(cell.normals, float)
    D = np.asarray(cell.offsets, float)
    if r == 0.0:
        return np.array(cell.vertices, float)
    size = polytope.extent(cell.vertices)
    centre = np.asarray(cell.centroid, float)
    if float(np.min(D - N @ centre)) * (1.0 - CORE_MARGIN) > r:
        # the centroid is well inside the eroded cell: no linear programme needed
        try:
            return _halfspace_vertices(N, D - r, centre, size)
        except Exception:       # pragma: no cover - qhull trouble: take the general path
            pass
    _, r_in = polytope.inscribed_ball(N, D)
    if not r < r_in * (1.0 - CORE_MARGIN):
        raise JointError(f"a radius below the block's inradius ({r_in:.6g} m)", f"{r!r} m", "radius")
    try:
        return polytope.vertices_of(N, D - r, size=size)
    except (polytope.PolytopeError, ValueError) as e:
        raise JointError(f"a radius that leaves the block a core ({e})", f"{r!r} m", "radius") from None


def _halfspace_vertices(N: np.ndarray, D: np.ndarray, interior: np.ndarray, size: float) -> np.ndarray:
    """polytope.vertices_of(N, D, size) with a known interior point (no linear programme):
    the corners of {x : N @ x <= D}, those closer than 1e3 * REL_TOL * size merged."""
    hs = np.hstack([N, -D[:, None]])
    V = HalfspaceIntersection(hs, interior).intersections
    V = V[np.all(np.isfinite(V), axis=1)]
    tol = 1e3 * polytope.REL_TOL * size
    out: list[np.ndarray] = []
    for v in V:
        if not any(np.max(np.abs(v - w)) <= tol for w in out):
            out.append(v)
    W = np.array(out)
    return W[np.sort(ConvexHull(W).vertices)]
