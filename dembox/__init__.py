"""dembox: discrete element simulation of rock avalanches with spheropolyhedral blocks."""
import os as _os

__version__ = "0.1.0"

#: the revision of the model's results: raised whenever a change of the engine alters a
#: trajectory (a change that only saves work keeps it).  Saved packings are keyed by it
#: and run files record it; a run file of another revision is not resumed (it would mix
#: two models).  1: up to the contact hand-overs; 2: a contact that takes over an
#: existing overlap starts on the unloading line (docs/physics.md, "Hand-overs"); 3: a
#: vertex leaving a face of a convex core opens when it is in front of a listed face,
#: instead of being carried as a deep contact onto a neighbouring face less than 60 deg
#: away that it is behind (polyhedra with close faces, bevelled bricks; boxes and the
#: paper's plain bricks are unchanged bit for bit: tests/test_bit_identity.py); 4: the
#: stored tangential force of a contact turns with the pair's mean spin about the contact
#: normal (objectivity; docs/physics.md, "Contact law"), not only with the normal's tilt;
#: 5: the normal force applied at the steps where an impact starts, turns from loading to
#: unloading or opens is corrected for where the event falls within the step (restitution
#: exact to the step's phase; docs/physics.md, "Impacts within the steps"), and
#: [simulation] handover chooses how a take-over starts.
PHYSICS_VERSION = 5

# A process started by one of ours (a worker of a study, of Dask) inherits the kernel cache
# directory that dembox.engine chose (NUMBA_CACHE_DIR under ~/.cache/dembox/numba/<hash>);
# forget it, so that dembox.engine sets it again itself and files the kernels by their place
# in the package as in the parent (see dembox/engine/__init__.py).  A directory set by the
# user elsewhere is left alone.
_inherited = _os.environ.get("NUMBA_CACHE_DIR")
if _inherited:
    _base = _os.environ.get("XDG_CACHE_HOME") or _os.path.join(_os.path.expanduser("~"), ".cache")
    if _os.path.dirname(_os.path.abspath(_inherited)) == _os.path.join(_os.path.abspath(_base), "dembox", "numba"):
        del _os.environ["NUMBA_CACHE_DIR"]
