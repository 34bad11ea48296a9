"""A scene compiles only the kernels it uses, and every variant gives the same bits.

The engine's kernels come in variants (loop.step_kernels: serial or in threads, with or
without the edge-edge narrow phase; the rebuild's kernels serial or in threads).  A scene
of one body runs the serial kernels only; spheres on a plate have no edge-edge pairs and
run no edge kernel.  Checked in fresh processes (a test process has run other scenes): the
variant makers record the variants a scene made; a variant never types the branches of
the others (the last test but one).  Then a heap of bricks stepped
with the serial and with the parallel variant: the same state, bit for bit.
"""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from conftest import BRICK_BRICK, BRICK_SUPPORT, add_pair, base_scenario, floor, scenario
from test_determinism import heap_of_bricks
from dembox.engine.simulation import Simulation
from dembox.model import build_model

_PROBE = r"""
import json, sys, tomli_w
from dembox.scenario import parse_scenario
from dembox.model import build_model
from dembox.engine.simulation import Simulation
from dembox.engine import broad_phase, groups, history, loop, surface
doc = json.loads(sys.argv[1])
sim = Simulation(build_model(parse_scenario(tomli_w.dumps(doc), source="<probe>")))
sim.initialise()
sim.advance(300)
print(json.dumps({
    "parallel": sim.parallel, "edges": sim.edges, "contacts": sim.n_contacts,
    "step_variants": sorted([list(k) for k in loop._STEP_KERNELS]),
    # the parallel kernels called from Python (compiled or loaded from the cache when used)
    "parallel_rebuild_kernels": sum(len(k.signatures) for k in (
        broad_phase._pairs_parallel, groups._groups_to_scratch, groups._place_groups, history._transfer_parallel)),
    # the terrain surfaces' listing (typed only where the scene has a surface: the branch is
    # pruned on the None argument, surface.surfaces_of)
    "surface_kernels": sum(len(k.signatures) for k in (surface.surface_pair_groups, surface.surface_near)),
}))
"""


def _probe(doc) -> dict:
    out = subprocess.run([sys.executable, "-c", _PROBE, json.dumps(doc)], check=True, capture_output=True,
                         text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _brick_on_floor() -> dict:
    doc = base_scenario(duration=0.05)
    # resting on the plate's surface (y = 0.001), overlapping by its weight's share (0.6 um)
    doc["bodies"] = [{"shape": "brick", "material": "brick", "position": [0.0, 0.0085 - 6e-7, 0.0]}]
    add_pair(doc, "brick", "forex", BRICK_SUPPORT)
    return floor(doc)


def _spheres_on_floor() -> dict:
    doc = base_scenario(duration=0.05)
    doc["shapes"] = {"ball": {"type": "sphere", "radius": 0.01}}
    doc["materials"]["rock"] = {"density": 2600.0}
    doc["bodies"] = [{"shape": "ball", "material": "rock", "position": [0.03 * k, 0.011 - 1e-6, 0.0]}
                     for k in range(3)]
    add_pair(doc, "rock", "forex", BRICK_SUPPORT)
    add_pair(doc, "rock", "rock", BRICK_BRICK)
    return floor(doc)


def test_one_body_compiles_no_parallel_variant():
    got = _probe(_brick_on_floor())
    assert got["contacts"] > 0                      # resting on the floor: the contact kernels ran
    assert not got["parallel"] and got["edges"]
    assert got["step_variants"] == [[False, True]]
    assert got["parallel_rebuild_kernels"] == 0
    assert got["surface_kernels"] == 0              # no terrain surface: none of its listing compiled


def test_spheres_on_a_plate_compile_no_edge_kernel():
    got = _probe(_spheres_on_floor())
    assert got["contacts"] >= 3                     # each ball on the plate
    assert not got["edges"]
    assert got["step_variants"] == [[False, False]]


def test_a_variant_does_not_compile_the_branch_of_the_other():
    """What the variants rely on: a kernel made by a factory with a constant flag (as
    loop._make_advance, loop._make_evaluate_chunk) does not type, let alone compile,
    the branch of the other value: Numba prunes a branch on a closure constant before
    typing.  The pruned branch here could not be typed at all."""
    from numba import njit

    @njit
    def untypable(x):
        return x.no_such_attribute

    def make(edges):
        @njit
        def kernel(x):
            if edges:
                return untypable(x)
            return x + 1.0
        return kernel

    assert make(False)(1.0) == 2.0
    assert untypable.signatures == []


def test_serial_and_parallel_variants_give_the_same_bits():
    doc = heap_of_bricks(n=64)
    states = []
    for parallel in (False, True):
        sim = Simulation(build_model(scenario(doc)))
        assert sim.parallel          # 64 bodies: the parallel variant by default
        sim.parallel = parallel
        sim.initialise()
        sim.advance(1500)
        states.append((sim.checkpoint(), sim.rebuilds, sim.n_contacts))
    (a, rebuilds, contacts), (b, _, _) = states
    assert rebuilds > 2 and contacts > 30             # a real, colliding heap
    for key in a:
        assert np.asarray(a[key]).tobytes() == np.asarray(b[key]).tobytes(), key
