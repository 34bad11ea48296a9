"""The engine seen from Python: owns the arrays, drives the kernels, measures.

No physics here beyond bookkeeping: the kernels do the work (loop.py the step,
broad_phase.py, groups.py and history.py the list rebuilds, contact_law.py the law and
its energies).  It chooses the scene's kernel variants (threads or not, edge-edge groups
or not: loop.step_kernels) once.
"""
from __future__ import annotations

import numpy as np

from ..model import CONTACT_FIELDS, STATE_FIELDS, Contacts, Features, Model, Pairs, State
from . import broad_phase, groups, history, loop
from .contact_law import (E_ADDED_HANDOVER_BB, E_ADDED_HANDOVER_BS, E_DISS_FRICTION_BB, E_DISS_FRICTION_BS,
                          E_DISS_NORMAL_BB, E_DISS_NORMAL_BS, N_ENERGY_ACC, contact_energy_sums)
from .detection import KIND_NAMES, SIDE_EDGE_EDGE
from .records import ContactSet, StepParams, StepScratch, VerletRef

PARALLEL_MIN_BODIES = 32
#: a fast body's skin at a rebuild: what its last step's displacement bound covers in this
#: many steps (at least the configured skin, at most the body's reach: core circumradius
#: plus radius, or the skin if larger), so that the lists of a fast body last about half
#: as many steps, whatever its speed
SKIN_STEPS = 48
_INT_FIELDS = {"body_i", "body_j", "key", "side", "vertex", "other", "feat_start", "feat_stop", "kind", "material"}
_VEC_FIELDS = {"ft", "point", "normal", "force"}


# how checkpoints number the candidate features: per body (files written before the shape
# tables) or as rows of the shape tables (now)
FEATURE_INDEX_BODY = 0
FEATURE_INDEX_SHAPE = 1


def body_to_shape_features(geo, c, ftype, findex):
    """Candidate features numbered per body (global face / edge / vertex indices) turned
    into rows of the shape tables, for checkpoints written before the shape tables."""
    from .detection import FEATURE_EDGE, FEATURE_FACE, FEATURE_VERTEX, SIDE_VERTEX_OF_I
    out = findex.copy()
    for g in range(c.body_i.shape[0]):
        other = c.body_j[g] if c.side[g] == SIDE_VERTEX_OF_I else c.body_i[g]
        s = geo.shape_index[other]
        for k in range(c.feat_start[g], c.feat_stop[g]):
            if ftype[k] == FEATURE_FACE:
                out[k] = findex[k] - geo.face_start[other] + geo.shape_face_start[s]
            elif ftype[k] == FEATURE_EDGE:
                out[k] = findex[k] - geo.edge_start[other] + geo.shape_edge_start[s]
            elif ftype[k] == FEATURE_VERTEX:
                out[k] = findex[k] - geo.vert_start[other] + geo.shape_vert_start[s]
    return out


#: the keys of Simulation.energies, sorted: the order of a checkpoint's initial_energy
ENERGY_KEYS = tuple(sorted((
    "kinetic_translational", "kinetic_rotational", "potential", "elastic_normal_body_body",
    "elastic_normal_body_support", "elastic_tangential_body_body", "elastic_tangential_body_support",
    "dissipated_normal_body_body", "dissipated_normal_body_support", "dissipated_friction_body_body",
    "dissipated_friction_body_support", "added_handover_body_body", "added_handover_body_support",
    "kinetic", "elastic", "dissipated", "added", "total")))
#: the same for checkpoints written before take-overs were booked (no added_* terms)
ENERGY_KEYS_BEFORE_HANDOVER = tuple(k for k in ENERGY_KEYS if not k.startswith("added"))


def initial_energy_from_array(values) -> dict | None:
    """A checkpoint's initial_energy array as the dict of Simulation.energies (older
    checkpoints: the added terms zero); None when its length fits neither layout."""
    arr = np.asarray(values, float).ravel()
    for keys in (ENERGY_KEYS, ENERGY_KEYS_BEFORE_HANDOVER):
        if arr.shape[0] == len(keys):
            out = dict(zip(keys, (float(x) for x in arr)))
            for k in ENERGY_KEYS:
                out.setdefault(k, 0.0)
            return out
    return None


def uninitialised_contacts(n: int) -> Contacts:
    """n contact groups, every field uninitialised (np.empty): for a rebuild, which
    writes the identity fields and history.transfer_history all the others."""
    return Contacts(**{name: np.empty((n, 3) if name in _VEC_FIELDS else n,
                                      np.int64 if name in _INT_FIELDS else np.float64)
                       for name in CONTACT_FIELDS})


class EngineError(RuntimeError):
    """The run cannot go on (non-finite values, energy growth)."""


def empty_contacts(n: int) -> Contacts:
    """n contact groups with no history (gap_ref -inf: no gap known), one array per field.
    (Packing the per-step fields into one record per group was measured on the ordered
    40 l pile, bit-identical: no gain beyond the host's noise, and slower force sums;
    BENCHMARKS.md, session 6.)"""
    fields = {}
    for name in CONTACT_FIELDS:
        if name in _INT_FIELDS:
            fields[name] = np.zeros(n, np.int64)
        elif name in _VEC_FIELDS:
            fields[name] = np.zeros((n, 3))
        else:
            fields[name] = np.zeros(n)
    fields["gap_ref"][:] = -np.inf      # no gap known: evaluated (loop._evaluate_group)
    fields["material"][:] = -1          # the bodies' own materials
    return Contacts(**fields)


class Simulation:
    """State of one run: bodies, contact groups with their history, Verlet lists, energy."""

    def __init__(self, model: Model):
        self.model = model
        self._domain_extent = {}        # mark_left_domain's cache
        self._shape_boxes = None        # broad_phase.shape_boxes, computed at the first rebuild
        geo = model.geometry
        nb = model.nbody
        nv = geo.body_vertices.shape[0]
        nf = geo.body_normals.shape[0]
        init = model.initial
        self.state = State(
            pos=init["pos"].copy(), quat=init["quat"].copy(), vel=init["vel"].copy(),
            angvel=init["angvel"].copy(), angvel_half=np.zeros((nb, 3)), angmom=np.zeros((nb, 3)),
            acc=np.zeros((nb, 3)), angacc=np.zeros((nb, 3)), force=np.zeros((nb, 3)),
            torque=np.zeros((nb, 3)), rot=np.zeros((nb, 3, 3)), world_vertices=np.zeros((nv, 3)),
            world_normals=np.zeros((nf, 3)))
        self.contacts_ = empty_contacts(0)
        self.features = Features(ftype=np.zeros(0, np.int64), findex=np.zeros(0, np.int64))
        self.pairs = self._pairs_of(self.contacts_)
        self.ref_pos = np.zeros((nb, 3))
        self.ref_quat = np.zeros((nb, 4))
        # counts = [step, rebuilds]
        self.counts = np.zeros(2, np.int64)
        self.energy_acc = np.zeros(N_ENERGY_ACC)
        self.flags = np.zeros(max(model.nfree, 1), np.int64)
        self.moved = np.zeros(max(model.nfree, 1))
        #: per free body: the odometer (a bound on the path length of its core points since
        #: the last rebuild, m) and the last step's displacement bound (records.VerletRef)
        self.travel = np.zeros((max(model.nfree, 1), 2))
        #: scratch of the contact evaluation, one entry per contact group
        self.work = np.zeros(0, np.int64)
        #: leave out the contact groups proven apart (exact: the same result either way)
        self.skip_apart = True
        #: step the groups likely to be evaluated in a dense copy ("hot groups", below;
        #: exact: the same result either way)
        self.use_hot = True
        #: the hot groups (indices into contacts_, increasing) chosen at the last rebuild
        self.hot_index = np.zeros(0, np.int64)
        #: their dense copy while the kernels run (empty outside _hot_groups)
        self.hot = empty_contacts(0)
        self.dt = model.time_step.dt
        #: the configured Verlet skin (m): every body's at least (next_skins)
        self.skin = model.skin
        #: each body's skin at the last rebuild (m; supports: unused), and how far it may
        #: move before the next (records.VerletRef.limit: _set_skins)
        self.body_skin = np.zeros(nb)
        self.move_limit = np.zeros(nb)
        self.initial_energy = None
        # the energy guard: the lowest mechanical energy seen by check_energy since the reference
        # `initial_energy` was taken (None until the first check; restarts with a new reference)
        self.mechanical_min = None
        self._mechanical_min_of = None
        # 0: a support taken out of the scene, or a free body that left the domain
        self.active = np.ones(nb, np.int64)
        #: (body, time) of the free bodies found out of the domain since the last call of
        #: take_left_domain (the runner reports them)
        self.newly_left = []
        # threads pay off from a few dozen bodies; below, the serial kernels (same results)
        self.parallel = model.nfree >= PARALLEL_MIN_BODIES
        self.law = model.law
        #: which bodies may touch at all (broad_phase.touch_tables of the law's collide table;
        #: the stages change the law's numbers, never which pairs collide)
        self.touch = broad_phase.touch_tables(model.geometry, model.law.collide)
        self._set_skins(np.full(nb, float(model.skin)))
        #: the scene can have edge-edge groups (loop.scene_has_edge_pairs): the kernel variant
        #: with the edge narrow phase (a rebuild that finds one switches to it)
        self.edges = loop.scene_has_edge_pairs(model.geometry)
        self.group_workspace = groups.GroupWorkspace()
        #: new groups per chunk of the history transfer (a work size, not a result)
        self.transfer_chunk = history.TRANSFER_CHUNK

    # ------------------------------------------------------------------ the kernels' bundles
    def contact_set(self) -> ContactSet:
        """The contact groups as the kernels take them (records.ContactSet)."""
        return ContactSet(self.contacts_, self.hot, self.features, self.pairs)

    def verlet(self) -> VerletRef:
        """The Verlet-list reference and trigger arrays (records.VerletRef), the
        Simulation's own arrays (the kernels update them in place)."""
        return VerletRef(self.ref_pos, self.ref_quat, self.moved, self.travel, self.active, self.move_limit)

    def step_params(self, start_up: bool = False) -> StepParams:
        """The step's parameters (records.StepParams); start_up: the evaluation at t = 0
        (dt 0, every group evaluated)."""
        if start_up:
            return StepParams(0.0, self.model.gravity, False)
        return StepParams(float(self.dt), self.model.gravity, bool(self.skip_apart))

    def scratch(self) -> StepScratch:
        return StepScratch(self.counts, self.flags, self.work)

    @property
    def kernels(self) -> loop.StepKernels:
        """The kernels of this scene's variant (loop.step_kernels: made once per process),
        from `parallel` and `edges`."""
        return loop.step_kernels(self.parallel, self.edges)

    def _pairs_of(self, c: Contacts) -> Pairs:
        """The pair blocks of the contact groups c (model.Pairs), with their summaries."""
        blocks = groups.pair_blocks(self.model.nbody, c.body_i, c.body_j, c.gap_ref, c.kind)
        n = blocks[1].shape[0]
        return Pairs(*blocks, travel=np.zeros(n), hot_start=np.zeros(n + 1, np.int64),
                     hot_index=np.zeros(0, np.int64), cold_gap=np.full(n, -np.inf))

    # ------------------------------------------------------------------ hot groups
    # Of the million groups of a 10 000-brick pile, a step evaluates the few per brick
    # not proven apart (touching, within reach), one group in about 30: spread over
    # the group arrays, each costs a cache line per field, 2-3 times its arithmetic
    # (BENCHMARKS.md, session 8).  While the kernels run, the groups the last rebuild
    # found evaluated (history.transfer_history: new_hot) live in a dense copy, `hot`,
    # and their entries in contacts_ are stand-ins (gap_ref +inf, kind 0) that the
    # kernels pass over; the force sums still visit every group in index order
    # (loop._accumulate_body), so the results are bit-identical with or without the
    # copy, whichever groups it holds.  Outside the kernels, contacts_ is whole again.
    def _hot_enter(self) -> None:
        idx = self.hot_index
        if idx.shape[0] == 0:
            return
        c = self.contacts_
        self.hot = Contacts(**{name: getattr(c, name)[idx] for name in CONTACT_FIELDS})
        c.gap_ref[idx] = np.inf
        c.kind[idx] = 0
        start = self.pairs.start
        hot_start = np.searchsorted(idx, start).astype(np.int64)
        # the other groups' smallest bound, for the blocks with hot groups (-inf: listed whole)
        cold_gap = np.where(np.diff(hot_start) > 0, np.minimum.reduceat(c.gap_ref, start[:-1]), -np.inf) \
            if start.shape[0] > 1 else np.zeros(0)
        self.pairs = self.pairs._replace(hot_start=hot_start, hot_index=idx, cold_gap=cold_gap)

    def _hot_leave(self) -> None:
        idx = self.hot_index
        if self.pairs.hot_index.shape[0] == 0:
            return
        c = self.contacts_
        for name in CONTACT_FIELDS:
            getattr(c, name)[idx] = getattr(self.hot, name)
        self.hot = empty_contacts(0)
        self.pairs = self.pairs._replace(hot_start=np.zeros(self.pairs.start.shape[0], np.int64),
                                         hot_index=np.zeros(0, np.int64),
                                         cold_gap=np.full(self.pairs.body_i.shape[0], -np.inf))

    def _choose_hot(self, hot_flags) -> None:
        """The hot groups from now on (flags per group of contacts_; none unless both
        the skipping and the hot copy are on)."""
        if self.use_hot and self.skip_apart:
            self.hot_index = np.flatnonzero(hot_flags).astype(np.int64)
        else:
            self.hot_index = np.zeros(0, np.int64)

    def _initial_forces(self) -> None:
        self._hot_enter()
        try:
            # contacts start with no history, every group evaluated (dt 0, no skipping)
            self.kernels.initial_forces(self.model.geometry, self.law, self.state, self.contact_set(), self.verlet(),
                                        self.step_params(start_up=True), self.scratch())
        finally:
            self._hot_leave()

    # ------------------------------------------------------------------ scene changes
    def remove_supports(self, names) -> None:
        """Take supports out of the scene (their contacts open at once)."""
        index = {name: b for b, name in enumerate(self.model.body_names) if b >= self.model.nfree}
        for name in names:
            if name not in index:
                raise KeyError(name)
            self.active[index[name]] = 0
        self.rebuild(removing_supports=True)
        self._initial_forces()

    def set_law(self, law) -> None:
        """Contact parameters from now on (a stage's overrides); histories are kept."""
        self.law = law

    # ------------------------------------------------------------------ running
    @property
    def step(self) -> int:
        return int(self.counts[0])

    @property
    def rebuilds(self) -> int:
        return int(self.counts[1])

    @property
    def time(self) -> float:
        return self.step * self.dt

    def rebuild(self, removing_supports: bool = False) -> None:
        """New Verlet lists at the current positions; history carried over by identity.

        Raises EngineError when a contact deeper than r_i + r_j loses its group (its
        features left the candidate lists: the model cannot follow it), except while
        supports are being removed (their contacts open at once)."""
        geo = self.model.geometry
        st = self.state
        self.mark_left_domain()
        if self._shape_boxes is None:
            self._shape_boxes = broad_phase.shape_boxes(geo)
        skins = self.next_skins()
        pair_i, pair_j = broad_phase.body_pairs(geo, st.pos, st.world_vertices, st.world_normals, skins,
                                                self.active, st.rot, parallel=self.parallel,
                                                boxes=self._shape_boxes, touch=self.touch)
        lists = groups.build_groups(geo, st, skins, pair_i, pair_j, self.group_workspace,
                                    parallel=self.parallel)
        new = uninitialised_contacts(lists.body_i.shape[0])
        for name in lists._fields[:-1]:
            getattr(new, name)[:] = getattr(lists, name)
        if not self.edges and np.any(lists.side == SIDE_EDGE_EDGE):
            self.edges = True       # (scene_has_edge_pairs said no: a safeguard)
        old = self.contacts_
        rsum_old = geo.radius[old.body_i] + geo.radius[old.body_j]
        deep_old = (old.kind != 0) & (old.overlap > rsum_old)
        features = lists.features
        hot_flags = np.empty(new.body_i.shape[0], np.int64)
        lost = history.transfer_history(old, old.body_i.shape[0], new, self.law, geo, self.energy_acc,
                                          self.features, features, self.pairs.start, self.pairs.travel, hot_flags,
                                          np.zeros(old.body_i.shape[0], np.int8), self.parallel,
                                          self.transfer_chunk)
        self._choose_hot(hot_flags)
        self.contacts_ = new
        self.work = np.empty(new.body_i.shape[0], np.int64)
        self.features = features
        self.pairs = self._pairs_of(new)
        self.ref_pos[...] = st.pos
        self.ref_quat[...] = st.quat
        self._set_skins(skins)
        self.travel[:, 0] = 0.0              # the body odometers restart (a diagnostic)
        self.counts[1] += 1
        if lost and not removing_supports:
            ratio = float(np.max(old.overlap[deep_old] / rsum_old[deep_old]))
            raise EngineError(self._deep_message(
                f"{lost} contact(s) deeper than the sum of the radii lost their candidate features at a "
                f"list rebuild (the deepest {ratio:.2f} x the sum of the radii)", np.unique(old.body_i[deep_old])))

    def _set_skins(self, skins) -> None:
        """The skins of new (or restored) lists, and how far each body may then move
        before the next rebuild: half its skin, so that two free bodies together close
        at most (s_i + s_j) / 2; its whole skin when no two free bodies of the scene can
        touch (one body, or [[interactions]] collide = false between them all): then only
        supports, which do not move, are listed, within s_i."""
        self.body_skin[...] = skins
        self.move_limit[...] = self.body_skin * (0.5 if self.touch.free_free else 1.0)

    def next_skins(self) -> np.ndarray:
        """The bodies' skins for a rebuild now (m, nbody): the configured skin, or for a
        body whose last step's displacement bound (travel[:, 1]) times SKIN_STEPS is more,
        that, up to its reach (core circumradius plus radius; the skin if larger).  The
        lists then hold every pair within (s_i + s_j) / 2 (s_i against a support) and last
        until some body has moved its limit (_set_skins): a fast body no longer rebuilds
        the lists of the whole scene every few steps (a slow one keeps the configured
        skin)."""
        geo = self.model.geometry
        n = self.model.nfree
        out = np.full(self.model.nbody, float(self.skin))
        reach = geo.core_radius[:n] + geo.radius[:n]
        wanted = SKIN_STEPS * self.travel[:n, 1]
        out[:n] = np.maximum(self.skin, np.minimum(wanted, np.maximum(reach, self.skin)))
        return out

    def initialise(self) -> None:
        geo = self.model.geometry
        st = self.state
        from ..shapes import quat_to_matrix
        for b in range(self.model.nfree):  # L = R I* R^T w
            R = quat_to_matrix(st.quat[b])
            st.angmom[b] = R @ (geo.inertia[b] * (R.T @ st.angvel[b]))
        loop.update_world_geometry(geo, st, 0, self.model.nbody)
        st.angvel_half[...] = st.angvel
        self.rebuild()
        self._initial_forces()
        self._check_flags()
        self.initial_energy = self.energies()

    def _check_flags(self) -> None:
        flags = self.flags[: self.model.nfree]
        if np.any(flags == loop.FLAG_NONFINITE):
            raise EngineError(
                f"non-finite position or velocity at step {self.step} (t = {self.time:.6g} s): "
                "the time step is too large for the stiffness, or bodies overlap deeply")
        if np.any(flags == loop.FLAG_LOST):
            raise EngineError(self._deep_message(
                "a contact could not be followed (a vertex went through the other core's surface with no "
                "face left to carry the contact on)", np.flatnonzero(flags == loop.FLAG_LOST)))

    def _deep_message(self, what: str, bodies) -> str:
        names = self.model.body_names
        shown = ", ".join(f"{int(b)} ({names[int(b)] or 'unnamed'})" for b in list(bodies)[:5])
        more = f" and {len(bodies) - 5} more" if len(bodies) > 5 else ""
        return (f"step {self.step} (t = {self.time:.6g} s): {what}; bodies {shown}{more}. The cores "
                "interpenetrated deeper than the contact lists can follow (beyond about twice the sum of the "
                "radii): the impact is too violent for this stiffness; raise kn, lower the speeds, round "
                "the blocks more or raise simulation.skin (docs/physics.md, deep contacts)")

    def advance(self, n_steps: int) -> None:
        """Advance exactly n_steps steps (rebuilding the Verlet lists when needed)."""
        remaining = int(n_steps)
        m = self.model
        # the displacement bounds of the current state (the apart-group skipping relies on
        # them; after initialise or restore they are not yet known)
        loop.displacement_since_rebuild(m.geometry, self.state, self.verlet(), self.dt)
        params = self.step_params()
        while remaining > 0:
            self._hot_enter()
            try:
                status, done = self.kernels.advance(m.geometry, self.law, self.state, self.contact_set(),
                                                    self.verlet(), params, self.scratch(), remaining)
            finally:
                self._hot_leave()
            remaining -= done
            if status in (loop.STATUS_NONFINITE, loop.STATUS_LOST_CONTACT):
                self._check_flags()
            elif status == loop.STATUS_REBUILD:
                self.rebuild()
                loop.displacement_since_rebuild(m.geometry, self.state, self.verlet(), self.dt)
                inside = self.active[: m.nfree] != 0
                limit = self.move_limit[: m.nfree]
                if np.any(inside & (self.moved[: m.nfree] > limit)):
                    b = int(np.argmax(np.where(inside, self.moved[: m.nfree] - limit, -np.inf)))
                    raise EngineError(
                        f"body {b} moves {self.moved[b]:.3g} m in one step (t = {self.time:.6g} s), more "
                        f"than its Verlet skin allows ({limit[b]:.3g} m of a skin of {self.body_skin[b]:.3g} m, "
                        "which grows with its speed up to its size): contacts could be missed; lower dt or raise "
                        "simulation.skin")

    # ------------------------------------------------------------------ the domain
    def left_domain_margin(self) -> float:
        """How far beyond every support a free body must be to count as out of the domain:
        twice the largest free-body reach (core circumradius + radius) plus the skin."""
        geo = self.model.geometry
        n = self.model.nfree
        return 2.0 * float(np.max(geo.core_radius[:n] + geo.radius[:n])) + self.skin

    def mark_left_domain(self) -> np.ndarray:
        """Take out of the contact detection the free bodies that can never touch a support
        again (called at every list rebuild); returns them.

        With gravity g: the body is entirely below the lowest point of the active supports
        (along g) by more than left_domain_margin and moves down (v . g >= 0); in free fall
        it only goes farther.  Without gravity: it is beyond the supports' bounding box on
        some axis by more than the margin and moves away along that axis.  Such a body
        keeps its free flight (the integration is the same) but is paired with nothing, is
        not put in the cell grid and triggers no rebuild; it stays out (a later stage that
        turns gravity does not bring it back).  A scene without supports has no domain."""
        m = self.model
        n = m.nfree
        geo = m.geometry
        st = self.state
        supports = [b for b in range(n, m.nbody) if self.active[b] != 0]
        if n == 0 or not supports:
            return np.zeros(0, np.int64)
        reach = geo.core_radius[:n] + geo.radius[:n]
        margin = self.left_domain_margin()
        pos, vel = st.pos[:n], st.vel[:n]
        g = np.asarray(m.gravity, float)
        gn = float(np.linalg.norm(g))
        # the supports' extent: fixed while the same supports stand under the same gravity
        # (a terrain surface has a million vertices: not scanned at every rebuild)
        key = (tuple(supports), tuple(g.tolist()))
        if key not in self._domain_extent:
            verts = np.concatenate([st.world_vertices[geo.vert_start[b]:geo.vert_start[b + 1]] for b in supports])
            rads = np.concatenate([np.full(geo.vert_start[b + 1] - geo.vert_start[b], geo.radius[b])
                                   for b in supports])
            if gn > 0.0:
                self._domain_extent[key] = float(np.max(verts @ (g / gn) + rads))
            else:
                self._domain_extent[key] = (np.min(verts - rads[:, None], axis=0),
                                            np.max(verts + rads[:, None], axis=0))
        if gn > 0.0:
            down = g / gn
            lowest = self._domain_extent[key]
            out = (pos @ down - reach > lowest + margin) & (vel @ down >= 0.0)
        else:
            lo, hi = self._domain_extent[key]
            beyond_hi = (pos - reach[:, None] > hi + margin) & (vel >= 0.0)
            beyond_lo = (pos + reach[:, None] < lo - margin) & (vel <= 0.0)
            out = np.any(beyond_hi | beyond_lo, axis=1)
        new = np.flatnonzero(out & (self.active[:n] != 0))
        if new.size:
            self.active[new] = 0
            self.newly_left.extend((int(b), self.time) for b in new)
        return new

    def take_left_domain(self) -> list:
        """The (body, time) pairs found out of the domain since the last call."""
        out, self.newly_left = self.newly_left, []
        return out

    @property
    def left_domain(self) -> np.ndarray:
        """The free bodies out of the domain (mark_left_domain)."""
        return np.flatnonzero(self.active[: self.model.nfree] == 0)

    def kinetic_energy_in_domain(self) -> float:
        """Kinetic energy of the free bodies still in the domain (all of them unless some
        left it: the same sum as energies() then)."""
        n = self.model.nfree
        inside = self.active[:n] != 0
        if np.all(inside):
            e = self.energies()
            return float(e["kinetic_translational"] + e["kinetic_rotational"])
        st = self.state
        m = self.model.geometry.mass[:n]
        kt = 0.5 * np.sum((m * np.einsum("ij,ij->i", st.vel[:n], st.vel[:n]))[inside])
        kr = 0.5 * np.sum(np.einsum("ij,ij->i", st.angvel[:n], st.angmom[:n])[inside])
        return float(kt + kr)

    # ------------------------------------------------------------------ measuring
    def contacts(self) -> dict:
        """The contacts now touching (copies), sorted by (i, j, key)."""
        c = self.contacts_
        touching = c.kind != 0
        return {name: getattr(c, name)[touching].copy() for name in CONTACT_FIELDS}

    @property
    def n_contacts(self) -> int:
        return int(np.count_nonzero(self.contacts_.kind))

    def energies(self) -> dict:
        """Energy terms (J) at the current step; definitions in docs/physics.md (the
        contacts' terms in one kernel: contact_law.contact_energy_sums)."""
        m = self.model
        geo = m.geometry
        nfree = m.nfree
        st = self.state
        mass = geo.mass[:nfree]
        vel = st.vel[:nfree]
        e = {}
        e["kinetic_translational"] = float(0.5 * np.sum(mass * np.einsum("ij,ij->i", vel, vel)))
        e["kinetic_rotational"] = float(0.5 * np.sum(np.einsum("ij,ij->i", st.angvel[:nfree],
                                                               st.angmom[:nfree])))
        e["potential"] = float(-np.sum(mass * (st.pos[:nfree] @ m.gravity)))
        c = self.contacts_
        law = self.law
        sums = contact_energy_sums(c.body_i, c.body_j, c.kind, c.material, c.overlap, c.ft, c.diss_normal,
                                   c.diss_friction, c.added_handover, geo.material, law.kn, law.en2, law.kt,
                                   nfree)
        acc = self.energy_acc
        e["elastic_normal_body_body"] = sums[0]
        e["elastic_normal_body_support"] = sums[1]
        e["elastic_tangential_body_body"] = sums[2]
        e["elastic_tangential_body_support"] = sums[3]
        e["dissipated_normal_body_body"] = float(acc[E_DISS_NORMAL_BB] + sums[4])
        e["dissipated_normal_body_support"] = float(acc[E_DISS_NORMAL_BS] + sums[5])
        e["dissipated_friction_body_body"] = float(acc[E_DISS_FRICTION_BB] + sums[6])
        e["dissipated_friction_body_support"] = float(acc[E_DISS_FRICTION_BS] + sums[7])
        e["added_handover_body_body"] = float(acc[E_ADDED_HANDOVER_BB] + sums[8])
        e["added_handover_body_support"] = float(acc[E_ADDED_HANDOVER_BS] + sums[9])
        e["kinetic"] = e["kinetic_translational"] + e["kinetic_rotational"]
        e["elastic"] = sum(e[k] for k in e if k.startswith("elastic_"))
        e["dissipated"] = sum(e[k] for k in e if k.startswith("dissipated_"))
        e["added"] = e["added_handover_body_body"] + e["added_handover_body_support"]
        e["total"] = e["kinetic"] + e["potential"] + e["elastic"] + e["dissipated"] - e["added"]
        return e

    def contact_counts(self) -> dict:
        c = self.contacts_
        touching = c.kind != 0
        support = c.body_j >= self.model.nfree
        out = {"body_body": int(np.sum(touching & ~support)), "body_support": int(np.sum(touching & support))}
        for kind, name in KIND_NAMES.items():
            out[name.replace("-", "_")] = int(np.sum(c.kind == kind))
        out["max_overlap"] = float(np.max(c.overlap[touching])) if np.any(touching) else 0.0
        return out

    def coordination(self) -> np.ndarray:
        """Number of bodies and supports each free body touches (int32, one per free body)."""
        c = self.contacts_
        nbody, nfree = self.model.nbody, self.model.nfree
        touching = c.kind != 0
        bi = c.body_i[touching].astype(np.int64)
        bj = c.body_j[touching].astype(np.int64)
        # a pair's groups may list it either way round (the vertices of each body on the other)
        pairs = np.unique(np.minimum(bi, bj) * nbody + np.maximum(bi, bj))
        i, j = pairs // nbody, pairs % nbody
        count = np.bincount(i, minlength=nbody) + np.bincount(j, minlength=nbody)
        return count[:nfree].astype(np.int32)

    def check_energy(self, tolerance: float = 0.05) -> None:
        """Stop the run when the mechanical energy grows: it can only fall.

        With only dissipative contacts under a fixed gravity, KE + PE + elastic
        never rises, neither above its initial value nor above any later one.  The
        growth is measured from the lowest value seen at a check since the
        reference (the start, or the start of the last stage that changed gravity
        or the contact law): an instability that sets in after much energy was
        dissipated (a dropped block at rest, a deposit) is caught as soon as one
        from rest would be.  We allow `tolerance` of the energy scale (initial
        kinetic and elastic energy, the potential energy released so far and the
        weight of the heaviest body times its size: an instability starts with one
        body, and a sum over the bodies would let one brick of a resting pile of 200
        jump by 18 cm unnoticed) before calling it an instability."""
        e = self.energies()
        e0 = self.initial_energy
        # the energy the contact model added at take-overs (docs/physics.md) is no instability
        mech = e["kinetic"] + e["potential"] + e["elastic"] - (e["added"] - e0.get("added", 0.0))
        mech0 = e0["kinetic"] + e0["potential"] + e0["elastic"]
        if self._mechanical_min_of is not e0 or self.mechanical_min is None:
            # a new reference: the lowest value restarts from it
            self._mechanical_min_of = e0
            self.mechanical_min = mech0
        lowest = min(self.mechanical_min, mech0)
        geo = self.model.geometry
        nfree = self.model.nfree
        size_scale = float(np.max(geo.mass[:nfree] * np.linalg.norm(self.model.gravity)
                                  * (geo.core_radius[:nfree] + geo.radius[:nfree]), initial=0.0))
        scale = (e0["kinetic"] + e0["elastic"] + max(e0["potential"] - e["potential"], 0.0)
                 + size_scale + 1e-300)
        if mech - lowest > tolerance * scale:
            since = "" if lowest >= mech0 else f" above its lowest value ({mech0 - lowest:.4g} J below the initial one)"
            raise EngineError(
                f"the mechanical energy grew by {mech - lowest:.4g} J{since} by t = {self.time:.6g} s, "
                f"more than {tolerance:.0%} of the {scale:.4g} J the bodies could have gained: "
                "the run is unstable; lower dt (or use dt = \"auto\") or the stiffness")
        self.mechanical_min = min(lowest, mech)

    # ------------------------------------------------------------------ checkpoints
    def checkpoint(self) -> dict:
        st = self.state
        out = {name: getattr(st, name).copy() for name in STATE_FIELDS}
        for name in CONTACT_FIELDS:
            out["contact_" + name] = getattr(self.contacts_, name).copy()
        out["feature_type"] = self.features.ftype.copy()
        out["feature_index"] = self.features.findex.copy()
        out["feature_index_space"] = FEATURE_INDEX_SHAPE
        out["ref_pos"] = self.ref_pos.copy()
        out["ref_quat"] = self.ref_quat.copy()
        out["travel"] = self.travel.copy()
        out["body_skin"] = self.body_skin.copy()
        out["counts"] = self.counts.copy()
        out["active"] = self.active.copy()
        out["energy_acc"] = self.energy_acc.copy()
        out["initial_energy"] = np.array([self.initial_energy[k] for k in ENERGY_KEYS])
        e0 = self.initial_energy
        fresh = self._mechanical_min_of is not e0 or self.mechanical_min is None
        out["energy_guard_min"] = float(e0["kinetic"] + e0["potential"] + e0["elastic"]) if fresh \
            else float(self.mechanical_min)
        out["step"] = int(self.counts[0])
        out["time"] = float(self.time)
        out["dt"] = float(self.dt)
        return out

    def restore(self, ckpt: dict) -> None:
        st = self.state
        for name in STATE_FIELDS:
            getattr(st, name)[...] = ckpt[name]
        c = empty_contacts(np.asarray(ckpt["contact_body_i"]).shape[0])
        for name in CONTACT_FIELDS:
            # the gap bounds are not restored: they refer to the pair odometers, which start
            # again from 0 (gap_ref -inf: every group is evaluated at the next step; the
            # results do not depend on what is skipped); checkpoints written before
            # hand-overs were booked: none booked so far (added_handover 0)
            if "contact_" + name in ckpt and name != "gap_ref":
                getattr(c, name)[...] = ckpt["contact_" + name]
        self.contacts_ = c
        self.work = np.empty(self.contacts_.body_i.shape[0], np.int64)
        findex = np.array(ckpt["feature_index"], np.int64)
        ftype = np.array(ckpt["feature_type"], np.int64)
        if int(ckpt.get("feature_index_space", FEATURE_INDEX_BODY)) == FEATURE_INDEX_BODY:
            findex = body_to_shape_features(self.model.geometry, self.contacts_, ftype, findex)
        self.features = Features(ftype=ftype, findex=findex)
        self.pairs = self._pairs_of(self.contacts_)
        self.hot = empty_contacts(0)
        self._choose_hot(self.contacts_.kind != 0)      # (no gap bounds yet: the touching ones)
        self.ref_pos[...] = ckpt["ref_pos"]
        self.ref_quat[...] = ckpt["ref_quat"]
        self.travel[...] = ckpt["travel"] if "travel" in ckpt else 0.0
        # the skins the restored lists were built with (checkpoints written before per-body
        # skins: the configured skin, which every list was built with then)
        self._set_skins(ckpt["body_skin"] if "body_skin" in ckpt else float(self.skin))
        self.counts[...] = ckpt["counts"]
        self.active[...] = ckpt["active"]
        acc = np.asarray(ckpt["energy_acc"], float)
        self.energy_acc[...] = 0.0
        self.energy_acc[: acc.shape[0]] = acc       # older checkpoints: fewer accumulators
        self.initial_energy = initial_energy_from_array(ckpt["initial_energy"])
        # the guard's lowest mechanical energy (checkpoints written before it: from the reference)
        self.mechanical_min = float(ckpt["energy_guard_min"]) if "energy_guard_min" in ckpt else None
        self._mechanical_min_of = self.initial_energy
        # rotation matrices and world geometry follow from the restored poses
        loop.update_world_geometry(self.model.geometry, st, 0, self.model.nbody)
