"""The bundles in which the engine's arrays travel between Python and the kernels.

The model's own records (Geometry, Law, State, Contacts, Features, Pairs) are in
dembox/model.py.  These group what one step needs besides them, so that a kernel takes a
few named records instead of twenty positional arrays.  Numba types each as a tuple of
its fields: a kernel compiled for one scene serves any other scene.

Shapes: nb bodies (free bodies first), nf free bodies (at least 1 entry), G contact
groups.
"""
from collections import namedtuple

#: the contact groups a step evaluates: `contacts` (model.Contacts, G groups), `hot` (the
#: dense copy of the hot groups while the engine steps, Simulation "hot groups"; empty:
#: none), `features` (model.Features: the candidate features of the vertex groups),
#: `pairs` (model.Pairs: the groups' pair blocks, their odometers and summaries)
ContactSet = namedtuple("ContactSet", ["contacts", "hot", "features", "pairs"])

#: the Verlet-list reference of the last rebuild and what the trigger reads:
#: ref_pos (nb, 3) m and ref_quat (nb, 4) the poses at the rebuild; moved (nf,) m, a bound
#: on how far any point of each free body will be from its place at the rebuild after
#: the next drift; travel (nf, 2) m: [:, 0] the body's odometer since the rebuild (a
#: diagnostic), [:, 1] the displacement bound of the next (or the last) step; active (nb,)
#: int64, 0 for a body out of the scene (a support removed, a free body that left the
#: domain: it triggers no rebuild); limit (nb,) m, how far each body may be from its place
#: at the rebuild before the next (the lists hold every pair within (s_i + s_j) / 2 of
#: touching, s_i against a support, s_b the body's skin: half its skin, or its whole skin
#: in a scene where no two free bodies can touch; Simulation.move_limit)
VerletRef = namedtuple("VerletRef", ["ref_pos", "ref_quat", "moved", "travel", "active", "limit"])

#: the parameters of a step, read by every kernel, changed by none: dt (s; 0 for the
#: start-up evaluation), gravity (3,) m/s2, skip (leave out the contact groups proven
#: apart: exact, the same results either way)
StepParams = namedtuple("StepParams", ["dt", "gravity", "skip"])

#: what the kernels write besides the state: counts (2,) int64 [steps, rebuilds]; flags
#: (nf,) int64 per free body, nonzero stops the run (loop.FLAG_*); work (G,) int64, the
#: contact evaluation's scratch
StepScratch = namedtuple("StepScratch", ["counts", "flags", "work"])

#: the identity of the contact groups of a new Verlet list (groups.build_groups), G groups
#: sorted by (body_i, body_j, key): body_i, body_j, key, side (detection.SIDE_*), vertex
#: (the vertex, or edge of i), other (the edge of j, -1 for a vertex group), feat_start,
#: feat_stop (the group's range of `features`); features: model.Features of the vertex
#: groups' candidate features (shape-table rows)
GroupLists = namedtuple("GroupLists", ["body_i", "body_j", "key", "side", "vertex", "other", "feat_start",
                                       "feat_stop", "features"])
