"""Numba kernels over flat arrays: geometry, detection, contact laws, integration, step loop.

Numba's on-disk cache (``cache=True``) only notices changes in the file of the
function it caches, not in the functions it calls from other modules.  To make a
stale cache impossible, the cache directory is keyed by a hash of every source
file of the package that holds kernels (``@njit``: the engine and a few others);
it is set before numba is first imported (unless the user set
``NUMBA_CACHE_DIR`` already).

Within that directory the kernels of a file are found by the file's place in the
package (``dembox/engine``), not by its absolute path as Numba does by default, so
that another checkout of the same sources (a fresh clone, a worktree) reuses the
compiled kernels instead of compiling them again (minutes).  Numba still checks
each entry against a hash of its file's contents.
"""
import hashlib
import os
import pathlib

_PACKAGE = pathlib.Path(__file__).resolve().parent.parent


def _kernel_files():
    for path in sorted(_PACKAGE.rglob("*.py")):
        text = path.read_bytes()
        if b"njit" in text:
            yield path, text


def _engine_source_hash() -> str:
    digest = hashlib.sha256()
    for path, text in _kernel_files():
        digest.update(path.relative_to(_PACKAGE).as_posix().encode())
        digest.update(text)
    return digest.hexdigest()[:16]


_OURS = "NUMBA_CACHE_DIR" not in os.environ
if _OURS:
    _base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    os.environ["NUMBA_CACHE_DIR"] = os.path.join(_base, "dembox", "numba", _engine_source_hash())
    import sys as _sys
    if "numba" in _sys.modules:  # numba was imported first: make it read the setting again
        from numba.core import config as _config
        _config.reload_config()


def _install_package_locator() -> None:
    """Put first among Numba's cache locators one that files the kernels of this package
    under their path inside it (see the module docstring); other functions are left to
    Numba's own locators.  Only with our cache directory, keyed by the sources' hash."""
    try:
        from numba.core import caching
        base = caching.UserProvidedCacheLocator
        impl = caching.CacheImpl
    except (ImportError, AttributeError):      # another Numba: its default locators
        return

    class PackageCacheLocator(base):
        @classmethod
        def get_suitable_cache_subpath(cls, py_file):
            rel = pathlib.Path(py_file).resolve().parent.relative_to(_PACKAGE.parent)
            return "_".join(rel.parts)

        @classmethod
        def from_function(cls, py_func, py_file):
            try:
                pathlib.Path(py_file).resolve().relative_to(_PACKAGE)
            except (ValueError, OSError):
                return None
            return super().from_function(py_func, py_file)

    if not any(c.__name__ == "PackageCacheLocator" for c in impl._locator_classes):
        impl._locator_classes.insert(0, PackageCacheLocator)


if _OURS:
    _install_package_locator()
