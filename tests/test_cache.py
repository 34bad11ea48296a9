"""The compiled-kernel cache (dembox/engine/__init__.py): keyed by the kernel sources'
hash, filed by the place of a file inside the package (so another checkout of the same
sources reuses it), never used for files outside the package."""
from __future__ import annotations

import os
import pathlib

import dembox.engine as engine
from dembox.engine import loop


def _locator():
    from numba.core import caching
    return next(c for c in caching.CacheImpl._locator_classes if c.__name__ == "PackageCacheLocator")


def test_kernels_are_filed_by_their_place_in_the_package_under_the_sources_hash():
    loc = _locator()
    assert loc.get_suitable_cache_subpath(loop.__file__) == "dembox_engine"
    found = loc.from_function(loop.step_kernels(False, True).advance.py_func, loop.__file__)
    assert found is not None
    assert found.get_cache_path() == os.path.join(os.environ["NUMBA_CACHE_DIR"], "dembox_engine")
    assert os.environ["NUMBA_CACHE_DIR"].endswith(engine._engine_source_hash())
    # every module with kernels is in the hash, the engine's and the others
    hashed = {p.relative_to(engine._PACKAGE).as_posix() for p, _ in engine._kernel_files()}
    assert {"engine/loop.py", "engine/detection.py", "fill_kernels.py", "analysis/geometry.py"} <= hashed


def test_functions_outside_the_package_are_left_to_numba(tmp_path: pathlib.Path):
    src = tmp_path / "elsewhere.py"
    src.write_text("def f():\n    return 1\n")
    ns: dict = {}
    exec(compile(src.read_text(), str(src), "exec"), ns)
    assert _locator().from_function(ns["f"], str(src)) is None


def _child_cache(env_dir):
    import subprocess
    import sys
    env = dict(os.environ)
    env.pop("NUMBA_CACHE_DIR", None)
    if env_dir is not None:
        env["NUMBA_CACHE_DIR"] = env_dir
    code = ("import os, dembox.engine; from numba.core import caching; "
            "print(os.environ['NUMBA_CACHE_DIR']); print(caching.CacheImpl._locator_classes[0].__name__)")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return out.stdout.split()


def test_worker_processes_inherit_the_same_cache_and_a_users_directory_is_kept(tmp_path):
    ours = os.environ["NUMBA_CACHE_DIR"]
    assert _child_cache(ours) == [ours, "PackageCacheLocator"]        # a worker of ours
    assert _child_cache(None) == [ours, "PackageCacheLocator"]        # a fresh process
    mine = str(tmp_path / "numba")
    assert _child_cache(mine) == [mine, "UserProvidedCacheLocator"]   # the user's choice
