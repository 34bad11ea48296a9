"""Same scenario, same result, bit for bit: from run to run and for 1 or 2 threads."""
from __future__ import annotations

import numba
import numpy as np

from conftest import BRICK_BRICK, BRICK_SUPPORT, add_pair, base_scenario, floor, scenario
from dembox.engine.simulation import Simulation
from dembox.model import build_model


def heap_of_bricks(n=216, seed=3):
    """n bricks with random orientations on a lattice above a floor, all moving towards its centre."""
    rng = np.random.default_rng(seed)
    doc = base_scenario(duration=1.0)
    side = int(np.ceil(np.sqrt(n / 6)))
    bodies = []
    for k in range(n):
        layer, rest = divmod(k, side * side)
        row, col = divmod(rest, side)
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        p = [0.0335 * row, 0.019 + 0.0335 * layer, 0.0335 * col]
        bodies.append({"shape": "brick", "material": "brick", "position": [float(x) for x in p],
                       "orientation": [float(x) for x in q],
                       "velocity": [float(x) for x in rng.normal(scale=0.05, size=3)]})
    centre = np.mean([b["position"] for b in bodies], axis=0)
    for b in bodies:   # converging: the heap collapses onto itself at once
        b["velocity"] = [float(x) for x in -25.0 * (np.array(b["position"]) - centre)]
    doc["bodies"] = bodies
    add_pair(doc, "brick", "brick", BRICK_BRICK)
    add_pair(doc, "brick", "forex", BRICK_SUPPORT)
    floor(doc)
    return doc


def final_state(doc, threads, steps):
    old = numba.get_num_threads()
    numba.set_num_threads(threads)
    try:
        sim = Simulation(build_model(scenario(doc)))
        sim.initialise()
        sim.advance(steps)
        out = sim.checkpoint()
        out["energies"] = np.array(list(sim.energies().values()))
        return out, sim
    finally:
        numba.set_num_threads(old)


def test_one_and_two_threads_give_identical_results():
    doc = heap_of_bricks()
    a, sim = final_state(doc, 1, 1500)
    assert sim.n_contacts > 50 and sim.rebuilds > 3       # a real, colliding heap
    b, _ = final_state(doc, min(2, numba.config.NUMBA_NUM_THREADS), 1500)
    c, _ = final_state(doc, 1, 1500)
    for key in a:
        x, y, z = np.asarray(a[key]), np.asarray(b[key]), np.asarray(c[key])
        assert x.tobytes() == y.tobytes(), key   # thread count
        assert x.tobytes() == z.tobytes(), key   # run to run


def test_the_history_transfer_gives_the_same_bits_in_any_chunks():
    """The rebuilds' history transfer runs in chunks of new groups, each merging the old
    groups of its bodies, and books the energy of the dropped groups in one pass in
    order: chunks of 8 groups (cut inside bodies' groups, hundreds of chunks on 2
    threads), of 37 (serial) and one chunk give the same state, history and energy bits."""
    doc = heap_of_bricks()
    out = []
    for chunk, threads in ((1 << 30, 1), (8, min(2, numba.config.NUMBA_NUM_THREADS)), (37, 1)):
        old = numba.get_num_threads()
        numba.set_num_threads(threads)
        try:
            sim = Simulation(build_model(scenario(doc)))
            sim.transfer_chunk = chunk
            sim.initialise()
            sim.advance(1500)
        finally:
            numba.set_num_threads(old)
        state = sim.checkpoint()
        state["energies"] = np.array(list(sim.energies().values()))
        out.append((state, sim.rebuilds, sim.contacts_.body_i.size))
    (a, rebuilds, groups), (b, _, _), (c, _, _) = out
    assert rebuilds > 3 and groups > 20 * 8               # several rebuilds, many chunks
    assert a["energy_acc"].any()                          # groups were dropped and booked
    for key in a:
        x, y, z = np.asarray(a[key]), np.asarray(b[key]), np.asarray(c[key])
        assert x.tobytes() == y.tobytes(), key
        assert x.tobytes() == z.tobytes(), key
