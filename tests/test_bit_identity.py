"""The engine's results, bit for bit: the SHA-256 of the final positions and quaternions
of three scenarios, for 1 and 2 threads, recorded before the engine was split into parts
(issue 16) with scripts/bit_hashes.py.  A change meant to keep results (a refactor, a
speed-up, a new kernel variant) must keep them; a change that moves results on purpose
bumps dembox.PHYSICS_VERSION and records the new hashes here, saying why.

brick_drop runs whole (32000 steps: one body, the serial kernels); the two small pours
stop after 20000 steps of their fill stage (200 bricks settling in the release box: the
parallel kernels, thousands of contacts, rebuilds, hand-overs), which keeps make test
short.  The full runs' hashes (small_random to rest at 94355 steps, small_ordered at
73450) are in BENCHMARKS.md with the command that checks them.

Each run is a fresh process with NUMBA_NUM_THREADS set (the thread count of a process
is fixed at its first parallel kernel), saved packings not reused.
"""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

from dembox import PHYSICS_VERSION

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

from bit_hashes import hash_in_subprocess  # noqa: E402

#: (scenario, steps or None for the whole run) -> (last step, sha256 of pos then quat)
RECORDED = {
    ("brick_drop.toml", None): (32000, "5e102ec018c60175fca12228fee54b55f14b4074177900d8153fcf7cdcbe942b"),
    ("small_random.toml", 20000): (20000, "3b17c2389a6b7189e0e92fcf10b4222850b97c5bdf1eb3d1287f0d40983295b0"),
    ("small_ordered.toml", 20000): (20000, "8dd11491bd7fc6117f357230eabcbec085a81664033f7bae55205184e779209b"),
}


def test_the_hashes_belong_to_this_physics_version():
    # recorded at physics version 5 (session 14: the normal force applied at the steps of an
    # impact's touch, turn and opening is corrected for where the event falls in the step,
    # which every impact feels; version 4 turned the stored tangential force with the pair's
    # spin; versions 2 and 3 had one set of hashes, 3 having changed only polyhedra whose
    # faces are less than 60 degrees apart); a new version must check or record its own hashes
    assert PHYSICS_VERSION == 5


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("scenario,steps", list(RECORDED))
def test_final_state_is_bit_identical_to_the_recorded_one(scenario, steps, threads):
    digest, step = hash_in_subprocess(ROOT / "scenarios" / scenario, threads, steps)
    assert (step, digest) == RECORDED[(scenario, steps)]
