"""A line instead of silence while Numba compiles the kernels (a first run, a new version).

Numba fires its "numba:compile" event only for a real compilation (a kernel loaded from
the on-disk cache fires none), so a run whose kernels are cached prints nothing.  The
first compilation of a dembox kernel prints, once per process,

    compiling the contact kernels (first run only) ...

and the time spent is counted (`compile_seconds`) for the run's closing line.
"""
from __future__ import annotations

import sys
import time
from contextlib import contextmanager

_state = {"depth": 0, "start": 0.0, "seconds": 0.0, "announced": False}


def compile_seconds() -> float:
    """Wall seconds spent compiling dembox kernels in this process so far."""
    return float(_state["seconds"])


@contextmanager
def announce_compilation(stream=None):
    """While inside, a compilation of a dembox kernel is announced on `stream` (default
    sys.stderr) the first time in the process."""
    from numba.core import event

    out = stream if stream is not None else sys.stderr

    class Listener(event.Listener):
        def on_start(self, ev):
            if not _is_ours(ev):
                return
            if _state["depth"] == 0:
                _state["start"] = time.perf_counter()
                if not _state["announced"]:
                    _state["announced"] = True
                    print("compiling the contact kernels (first run only; about a minute for a serial scene, "
                          "a few more for a parallel one) ...", file=out, flush=True)
            _state["depth"] += 1

        def on_end(self, ev):
            if not _is_ours(ev):
                return
            _state["depth"] -= 1
            if _state["depth"] == 0:
                _state["seconds"] += time.perf_counter() - _state["start"]

    listener = Listener()
    event.register("numba:compile", listener)
    try:
        yield
    finally:
        event.unregister("numba:compile", listener)


def _is_ours(ev) -> bool:
    func = getattr(ev.data.get("dispatcher"), "py_func", None)
    return getattr(func, "__module__", "").startswith("dembox.")
