"""Typed, validated scenario records (see docs/scenario.md).

Every vector is a tuple of Python floats; every record is frozen.  Instances
are produced by :func:`dembox.scenario.parse_scenario` and
:func:`dembox.scenario.load_scenario`, which have already checked every rule
in docs/scenario.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


@dataclass(frozen=True)
class Simulation:
    dt: float | None          # s; None = "auto"
    duration: float           # s
    gravity: Vec3             # m/s2, y is up
    seed: int
    dt_safety: float = 0.25   # fraction of the critical step taken by "auto", in (0, 1]
    allow_unstable_dt: bool = False
    skin: float | None = None  # m; None = automatic


@dataclass(frozen=True)
class Output:
    file: str                 # relative to the current working directory
    snapshot_every: float     # s of simulated time
    checkpoint_every: float   # s of simulated time


@dataclass(frozen=True)
class Material:
    name: str
    density: float            # kg/m3


@dataclass(frozen=True)
class Interaction:
    pair: tuple[str, str]     # as written in the file
    kn: float                 # N/m, loading stiffness
    en2: float                # unloading / loading stiffness, in (0, 1]
    kt_kn: float              # kt / kn
    mu: float                 # Coulomb friction coefficient

    def involves(self, a: str, b: str) -> bool:
        return (self.pair[0], self.pair[1]) in ((a, b), (b, a))


@dataclass(frozen=True)
class ShapeSpec:
    name: str
    type: str                                  # "box" | "polyhedron" | "sphere"
    radius: float                              # m, sweeping sphere radius
    size: Vec3 | None = None                   # box: outer size, rounding included
    vertices: tuple[Vec3, ...] | None = None   # polyhedron: core vertices (user frame)
    faces: tuple[tuple[int, ...], ...] | None = None  # polyhedron, optional


@dataclass(frozen=True)
class BodySpec:
    index: int
    name: str
    shape: str
    material: str
    position: Vec3            # centre of mass, m
    orientation: Quat         # unit Hamilton quaternion [w, x, y, z], body -> world
    velocity: Vec3 = (0.0, 0.0, 0.0)          # m/s
    angular_velocity: Vec3 = (0.0, 0.0, 0.0)  # rad/s, world frame


@dataclass(frozen=True)
class SupportSpec:
    index: int
    name: str
    type: str                 # "rectangle" | "box"
    material: str
    radius: float             # m
    origin: Vec3 | None = None       # rectangle
    u: Vec3 | None = None            # rectangle
    v: Vec3 | None = None            # rectangle
    size: Vec3 | None = None         # box (outer size, rounding included)
    position: Vec3 | None = None     # box centre, m
    orientation: Quat | None = None  # box, unit quaternion [w, x, y, z]


def _pair_key(a: str, b: str) -> tuple[str, str]:
    return (a, b) if a <= b else (b, a)


@dataclass(frozen=True)
class Scenario:
    format: int
    title: str
    simulation: Simulation
    output: Output
    materials: dict[str, Material]
    interactions: tuple[Interaction, ...]
    shapes: dict[str, ShapeSpec]
    bodies: tuple[BodySpec, ...]
    supports: tuple[SupportSpec, ...]
    text: str = field(repr=False)
    source: str
    canonical_hash: str

    def interaction(self, a: str, b: str) -> Interaction | None:
        """The interaction for the unordered material pair (a, b), or None."""
        for it in self.interactions:
            if it.involves(a, b):
                return it
        return None

    def used_pairs(self) -> list[tuple[str, str]]:
        """Material pairs that can touch, each written in alphabetical order, sorted.

        (m1, m2) for two free bodies of different materials; (m, m) when at
        least two free bodies are of material m; (m, s) for every free-body
        material m and support material s.  Supports never touch each other.
        """
        return sorted({p for p, _ in _used_pairs_with_witness(self.bodies, self.supports)})


def _used_pairs_with_witness(bodies, supports):
    """Yield (pair_key, (a_first, b_second, reason)) once per used pair, in file order."""
    seen: set[tuple[str, str]] = set()
    first_of: dict[str, int] = {}
    for b in bodies:
        for m, i in list(first_of.items()):
            key = _pair_key(m, b.material)
            if key not in seen:
                seen.add(key)
                yield key, (m, b.material, f"bodies[{i}] can touch bodies[{b.index}]")
        if b.material not in first_of:
            first_of[b.material] = b.index
        # (m, m) pairs appear when the second body of material m is seen (loop above).
    for m, i in first_of.items():
        for s in supports:
            key = _pair_key(m, s.material)
            if key not in seen:
                seen.add(key)
                yield key, (m, s.material, f"bodies[{i}] can touch supports[{s.index}] '{s.name}'")
