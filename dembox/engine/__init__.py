"""Numba kernels over flat arrays: geometry, detection, contact laws, integration, step loop.

Numba's on-disk cache (``cache=True``) only notices changes in the file of the
function it caches, not in the functions it calls from other modules.  To make a
stale cache impossible, the cache directory is keyed by a hash of every engine
source file; it is set before numba is first imported (unless the user set
``NUMBA_CACHE_DIR`` already).
"""
import hashlib
import os
import pathlib


def _engine_source_hash() -> str:
    digest = hashlib.sha256()
    here = pathlib.Path(__file__).resolve().parent
    for path in sorted(here.glob("*.py")):
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


if "NUMBA_CACHE_DIR" not in os.environ:
    _base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    os.environ["NUMBA_CACHE_DIR"] = os.path.join(_base, "dembox", "numba", _engine_source_hash())
    import sys as _sys
    if "numba" in _sys.modules:  # numba was imported first: make it read the setting again
        from numba.core import config as _config
        _config.reload_config()
