"""Typed, validated scenario records (see docs/scenario.md).

Every vector is a tuple of Python floats; every record is frozen.  Instances
are produced by :func:`dembox.scenario.parse_scenario` and
:func:`dembox.scenario.load_scenario`, which have already checked every rule
in docs/scenario.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:                      # no import at run time: the terrain readers load lazily
    from dembox.terrain.surface import TerrainSurface

    from .sizes import SizeLaw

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
    handover: str = "unloading"  # a take-over starts on the unloading line, or "loading" (from zero force)


@dataclass(frozen=True)
class Output:
    file: str                 # relative to the current working directory
    snapshot_every: float     # s of simulated time
    checkpoint_every: float   # s of simulated time
    # per-body fields stored at each snapshot (SNAPSHOT_FIELDS); only these are gathered
    fields: tuple[str, ...] = ("position", "orientation", "velocity", "angular_velocity")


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
    collide: bool = True      # False: the pair's bodies pass through each other (no law; the
                              # law's numbers are then 0, 1, 0, 0)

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
    # a bevelled box (type = "box" with bevel_deg in the file) is handed to the model as
    # type "polyhedron" with its computed core vertices and faces; size keeps the outer size
    bevel_deg: float = 0.0                     # degrees; 0 = plain box
    bevel_faces: int = 0                       # number of tilted faces (1..3), 0 = none
    # a block read or generated (type = "mesh", "points", "rockable" or "random_rock" in the
    # file; docs/shapes.md) is handed to the model as type "polyhedron" (or "sphere": a
    # one-vertex Rockable shape) with its core vertices; source keeps the file's type
    source: str | None = None                  # "mesh" | "points" | "rockable" | "random_rock"
    file: str | None = None                    # the file as written in the scenario
    path: str | None = None                    # that file, resolved (absolute)
    sha256: str | None = None                  # of the file's bytes
    loaded: bool = True                        # False: a file shape of a scenario parsed with
    #                                            load_files=False (vertices None)
    notes: tuple[str, ...] = field(default=(), compare=False)     # what reading it did (dembox check)
    warnings: tuple[str, ...] = field(default=(), compare=False)  # e.g. a strongly non-convex scan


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
    fill: int | None = None   # index in [[fills]] of the fill that made this body (None: [[bodies]])
    scale: float = 1.0        # size factor of the shape about its centre of mass (a fill's sizes)


#: the support types read from a file: a triangulated surface (TerrainSurface)
TERRAIN_TYPES = ("mesh", "grid")


@dataclass(frozen=True)
class SupportSpec:
    index: int
    name: str
    type: str                 # "rectangle" | "box" | "mesh" | "grid"
    material: str             # terrain: the material of every face the materials table leaves out
    radius: float             # m (terrain: the sweeping radius of every triangle)
    origin: Vec3 | None = None       # rectangle
    u: Vec3 | None = None            # rectangle
    v: Vec3 | None = None            # rectangle
    size: Vec3 | None = None         # box (outer size, rounding included)
    position: Vec3 | None = None     # box centre, m; mesh: the placement's translation, m
    orientation: Quat | None = None  # box, mesh: unit quaternion [w, x, y, z] (mesh frame -> world)
    container: str | None = None     # wall of the container box of this name (see ContainerSpec)
    wall: str | None = None          # which wall: base, gate, back, left, right or lid
    # terrain supports (type "mesh" or "grid"); a mesh's scale, orientation and position are
    # already applied to surface.vertices (world frame, m)
    file: str | None = None          # the file as written in the scenario
    path: str | None = None          # the file, resolved (absolute): relative to the scenario's directory
    scale: float = 1.0               # mesh: file units -> m
    map_origin: Vec3 | None = None   # grid: map point (E, Z, N) at the world origin (key `origin`)
    materials: tuple[tuple[str, str], ...] = ()   # group name (mesh) or integer code (grid) -> material,
    #                                               in file order (material_map() as a dict)
    material_file: str | None = None   # grid: raster of material codes, as written
    material_path: str | None = None   # grid: that raster, resolved (absolute)
    surface: "TerrainSurface | None" = field(default=None, compare=False, repr=False)
    #                                 the loaded surface (None for other types, and when the scenario
    #                                 was parsed with load_files=False)

    @property
    def is_terrain(self) -> bool:
        return self.type in TERRAIN_TYPES

    def material_map(self) -> dict[str, str]:
        """{group name or code: material} of a terrain support ({} for none)."""
        return dict(self.materials)

    def all_materials(self) -> tuple[str, ...]:
        """Every material the support's faces can have: `material` first, then those of the
        materials table in order (each once) -- TerrainSurface.materials of the loaded surface."""
        out = [self.material]
        for _, m in self.materials:
            if m not in out:
                out.append(m)
        return tuple(out)


#: the walls of a container box: (axis, side) of the face of the inner volume each one
#: closes, in the box frame: x along the box's length, from the gate (-x) to the back (+x);
#: y across, from left (-y) to right (+y) looking at the gate from inside; z depth, from
#: the base (-z) to the lid (+z)
WALL_FACES = {"gate": (0, -1), "back": (0, +1), "left": (1, -1), "right": (1, +1),
              "base": (2, -1), "lid": (2, +1)}
WALL_NAMES = ("base", "gate", "back", "left", "right", "lid")


@dataclass(frozen=True)
class ContainerSpec:
    """A box made of thin fixed walls ([[supports]] type = "box" with walls)."""
    index: int                # index in [[supports]]
    name: str
    material: str
    size: Vec3                # inner size: along the length (x), across (y), depth (z), m
    wall_thickness: float     # m, outer thickness of every wall (rounding included)
    radius: float             # m, rounding radius of the walls
    position: Vec3            # centre of the inner volume, world frame, m
    orientation: Quat         # box frame -> world
    walls: tuple[str, ...]    # the walls that exist, in file order

    def wall_support(self, wall: str) -> str:
        return f"{self.name}.{wall}"


@dataclass(frozen=True)
class StageSpec:
    """One stage of the run ([[stages]]); see docs/scenario.md."""
    index: int
    name: str
    duration: float | None            # s; None for until = "rest"
    until: str | None                 # "rest" or None
    max_duration: float | None        # s, cap of an until = "rest" stage
    rest_kinetic_energy: float | None  # J, threshold of until = "rest" (default filled in)
    rest_time: float                  # s, the kinetic energy stays below the threshold this long
    gravity: Vec3                     # m/s2 during the stage
    interactions: tuple[Interaction, ...]   # the full contact law of the stage (base + overrides)
    overridden: tuple[tuple[str, str], ...]  # pairs (alphabetical) whose values the stage overrides
    remove: tuple[str, ...]           # supports taken out at the stage's start (names, globs expanded)
    save_state: str | None            # packing file written when the stage ends

    @property
    def longest(self) -> float:
        """The longest the stage can last, s."""
        return self.duration if self.duration is not None else self.max_duration  # type: ignore[return-value]


@dataclass(frozen=True)
class FillSpec:
    """A [[fills]] entry: bodies generated inside a container (see dembox/fills.py).

    Reading the file resolves its count and the index of its first body; its bodies
    are placed when the model is built (dembox.fills.place_fills, Model.bodies)."""
    index: int
    name: str
    type: str                         # "random" | "ordered" | "jointed"
    container: str                    # jointed with a region: ""
    shape: str
    material: str
    count: int                        # bodies it makes (resolved from count / bulk_volume / bulk_density)
    bulk_volume: float | None         # m3, as given
    bulk_density: float | None        # kg/m3, as given
    bottom: str                       # wall the pile rests on (layers grow away from it)
    seed: int
    gap: float                        # m, clearance between bodies and walls as placed
    spacing: float | None = None      # random: lattice pitch, m (None = automatic)
    axes: tuple[str, str, str] = ("x", "y", "z")  # ordered: container axis of each body axis
    flips: bool = False               # ordered: random 180 degree turns about the body axes
    jitter: float = 0.0               # ordered: m, largest random shift of a site across the layers
    first_body: int = 0               # index of its first body among the free bodies (Model.bodies)
    # a mixture (shape = [...] in the file): shapes[k] with count or volume fractions[k]
    shapes: tuple[str, ...] = ()      # every shape of the fill (shape is shapes[0]); () = (shape,)
    fractions: tuple[float, ...] = ()  # one per shape, summing to 1
    fractions_by: str = "count"       # "count" | "volume"
    sizes: "SizeLaw | None" = None    # law of the equivalent diameter (dembox.scenario.sizes)
    # jointed: the region cut by joint sets (dembox.blocks.jointed); its cells are the bodies
    joints: tuple = ()                # dembox.blocks.jointed.JointSet of each set
    radius: float = 0.0               # jointed: m, the sweeping radius of every block
    min_volume: float | None = None   # jointed: m3, cells below are dropped (None: the default)
    region: "tuple | None" = None     # jointed without a container: (centre, quaternion, size)
    members: "object | None" = field(default=None, compare=False, repr=False)
    #                                   the drawn bodies (fill_lattice.Members) or the cut mass
    #                                   (jointed: dembox.blocks.jointed.JointedMass)

    @property
    def shape_names(self) -> tuple[str, ...]:
        """Every shape the fill's bodies are made of (before sizes)."""
        return self.shapes or ((self.shape,) if self.shape else ())


@dataclass(frozen=True)
class AnalysisSpec:
    """The [analysis] table: frame and thresholds of `dembox analyse` (docs/analysis.md).

    None means "the documented default, resolved from the run" (dembox/analysis/frame.py)."""
    origin: Vec3 = (0.0, 0.0, 0.0)            # m, world point of the frame's origin (the hinge)
    downstream: Vec3 = (1.0, 0.0, 0.0)        # world direction of x (made orthogonal to up)
    up: Vec3 | None = None                    # world direction of y; None: -gravity of the last stage
    surface: tuple[str, ...] | None = None    # supporting surface (support names, globs expanded)
    release_box: str | None = None            # container whose base's upstream end is phi_app's apex
    release_point: Vec3 | None = None         # m, world point: phi_app's apex (overrides release_box)
    release_stage: str | None = None          # stage whose start is the release
    cell: float = 0.01                        # m, grid cell along x and z
    subsamples: int = 3                       # sample columns per cell side
    edge_density: float | None = None         # kg/m2, areal-mass-density threshold of the deposit
    density_window: float | None = None       # m, side of the square window averaging that density
    join_distance: float | None = None        # m, deposit cells closer than this form one cluster
    min_cluster_fraction: float = 0.05        # clusters lighter than this fraction are outliers
    moving_speed: float = 0.05                # m/s, a body faster than this is still moving
    front_band: float | None = None           # m, band behind the front for its material velocity
    scan_resolution: float = 0.005            # m, cell of the scanner-like height H_scan (mean per cell)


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
    bodies: tuple[BodySpec, ...]              # the [[bodies]]; a fill's are placed by build_model
    supports: tuple[SupportSpec, ...]
    text: str = field(repr=False)
    source: str
    canonical_hash: str
    stages: tuple[StageSpec, ...] = ()        # empty: one stage of simulation.duration
    fills: tuple[FillSpec, ...] = ()
    containers: dict[str, ContainerSpec] = field(default_factory=dict)
    analysis: AnalysisSpec = field(default_factory=AnalysisSpec)

    files_loaded: bool = True                 # False: parsed with load_files=False (no terrain surface)
    #: shapes whose `file` is a glob: the group name -> its member shapes ("<name>/<file stem>"),
    #: which are in `shapes`; a fill naming the group takes all its members, in equal shares
    shape_groups: dict = field(default_factory=dict)

    @property
    def terrain_supports(self) -> tuple[SupportSpec, ...]:
        """The supports read from a file (type "mesh" or "grid"), in file order."""
        return tuple(s for s in self.supports if s.is_terrain)

    def interaction(self, a: str, b: str) -> Interaction | None:
        """The interaction for the unordered material pair (a, b), or None."""
        for it in self.interactions:
            if it.involves(a, b):
                return it
        return None

    def run_stages(self) -> tuple[StageSpec, ...]:
        """The stages the run goes through: [[stages]], or one stage of simulation.duration."""
        if self.stages:
            return self.stages
        return (StageSpec(index=0, name="run", duration=self.simulation.duration, until=None,
                          max_duration=None, rest_kinetic_energy=None, rest_time=0.0,
                          gravity=self.simulation.gravity, interactions=self.interactions,
                          overridden=(), remove=(), save_state=None),)

    @property
    def free_body_count(self) -> int:
        """Number of free bodies: the [[bodies]] and those the fills make."""
        return len(self.bodies) + sum(f.count for f in self.fills)

    def used_pairs(self) -> list[tuple[str, str]]:
        """Material pairs that can touch, each written in alphabetical order, sorted.

        (m1, m2) for two free bodies of different materials; (m, m) when at
        least two free bodies are of material m; (m, s) for every free-body
        material m and support material s.  Supports never touch each other.
        The bodies of the fills count (their number is known before they are placed).
        """
        return sorted({p for p, _ in _used_pairs_with_witness(self.bodies, self.supports, self.fills)})


def _material_witnesses(bodies, fills):
    """(index, material, who) of the free bodies, in order, as far as the used pairs can tell
    them apart: every [[bodies]] entry, then the first two bodies of each fill (the others
    are of the same material and add no pair)."""
    for b in bodies:
        yield b.index, b.material, f"bodies[{b.index}]"
    for f in fills:
        for k in range(min(f.count, 2)):
            yield f.first_body + k, f.material, f"fills[{f.index}] body '{f.name}[{k}]'"


def _used_pairs_with_witness(bodies, supports, fills=()):
    """Yield (pair_key, (a_first, b_second, reason)) once per used pair, in file order."""
    seen: set[tuple[str, str]] = set()
    first_of: dict[str, str] = {}
    for _, material, who in _material_witnesses(bodies, fills):
        for m, first in list(first_of.items()):
            key = _pair_key(m, material)
            if key not in seen:
                seen.add(key)
                yield key, (m, material, f"{first} can touch {who}")
        if material not in first_of:
            first_of[material] = who
        # (m, m) pairs appear when the second body of material m is seen (loop above).
    for m, first in first_of.items():
        for s in supports:
            mats = s.all_materials() if hasattr(s, "all_materials") else (s.material,)
            for sm in mats:
                key = _pair_key(m, sm)
                if key not in seen:
                    seen.add(key)
                    if getattr(s, "is_terrain", False):
                        how = ("its material" if sm == s.material
                               else "the material of part of it, from its materials table")
                        yield key, (m, sm, f"{first} can touch the terrain supports[{s.index}] "
                                           f"'{s.name}' ({s.type} {s.file}, {how})")
                    else:
                        yield key, (m, sm, f"{first} can touch supports[{s.index}] '{s.name}'")
