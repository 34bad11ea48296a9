#!/usr/bin/env python
"""What one evaluated contact group costs, and how much of it is the memory layout.

    OPENBLAS_NUM_THREADS=1 python scripts/profile_groups.py paper_ordered_40l.h5 --steps 50

Restores the run file's last checkpoint, advances `--steps` steps (so that the
groups carry gap bounds, as in a run), then times, on one thread, the groups a
step evaluates (those not proven apart), class by class (touching and
within-reach vertex and edge-edge groups):

* `geometry`: detection.vertex_group_contact / edge_group_contact alone;
* `reads`: a loop that only reads the fields an evaluation reads (contact
  record, both bodies' pose and velocities): the cost of reaching them;
* `full`: the narrow phase then loop._apply_contact (laws and history writes), as in a step;

each three ways:

* `in place`: the groups where they are in the run's arrays, in increasing order,
  as the step's evaluation pass visits them (one group in about 30 is evaluated);
* `records`: the same, with the float fields and the integer fields of a group
  packed into one record each (strided views, the layout tried in session 6 and 7);
* `compacted`: copies of just these groups' contact fields and candidate lists,
  dense and in the same order (the bodies' arrays unchanged).

Timed one class at a time, the groups lie farther apart than in a step (which
evaluates all classes together, a few groups apart in the same blocks): the
`in place` figures overstate what a step pays per group (BENCHMARKS.md, session 8).

The kernels are compiled here (not cached, about two minutes); the results of
`full` are timings only (the history is written over repeatedly).  Nothing is
written to the run file.  Medians of `--repeat` calls.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))


def kernels():
    from numba import njit

    from dembox.engine import loop
    from dembox.engine.detection import SIDE_EDGE_EDGE, edge_group_contact, vertex_group_contact

    @njit(cache=False, _nrt=False)
    def geometry(geo, st, c, feats, idx):
        total = 0.0
        for k in range(idx.shape[0]):
            g = idx[k]
            if c.side[g] == SIDE_EDGE_EDGE:
                kind, h, px, py, pz, nx, ny, nz, gap, lost = edge_group_contact(
                    c, g, geo, st.world_vertices, 1e-9)
            else:
                kind, h, px, py, pz, nx, ny, nz, gap, lost = vertex_group_contact(
                    c, feats, g, geo, st.world_vertices, st.pos, st.rot, 1e-9)
            total += h + px
        return total

    @njit(cache=False, _nrt=False)
    def reads(st, c, idx):
        total = 0.0
        for k in range(idx.shape[0]):
            g = idx[k]
            i = c.body_i[g]
            j = c.body_j[g]
            total += (c.fn[g] + c.overlap[g] + c.ft[g, 0] + c.point[g, 0] + c.normal[g, 0] + c.force[g, 0]
                      + c.diss_normal[g] + c.diss_friction[g] + c.added_handover[g] + c.gap_ref[g]
                      + c.kind[g] + c.feat_start[g] + c.vertex[g] + c.other[g])
            total += (st.pos[i, 0] + st.pos[j, 0] + st.vel[i, 0] + st.vel[j, 0] + st.angvel_half[i, 0]
                      + st.angvel_half[j, 0] + st.rot[i, 0, 0] + st.rot[j, 0, 0])
        return total

    @njit(cache=False, _nrt=False)
    def full(geo, law, st, c, feats, step, travel, flags, idx):
        for k in range(idx.shape[0]):
            g = idx[k]
            bound = loop._relative_step_bound(geo, st, travel, c.body_i[g], c.body_j[g], step.dt)
            if c.side[g] == SIDE_EDGE_EDGE:
                hit = edge_group_contact(c, g, geo, st.world_vertices, bound)
            else:
                hit = vertex_group_contact(c, feats, g, geo, st.world_vertices, st.pos, st.rot, bound)
            loop._apply_contact(geo, law, st, c, g, step, flags, bound, 0.0, hit)

    return geometry, reads, full


def compacted(c, feats, idx):
    """Dense copies of groups idx (their candidate lists renumbered)."""
    from dembox.model import Contacts, Features
    fields = {name: np.ascontiguousarray(getattr(c, name)[idx]) for name in Contacts._fields}
    lengths = c.feat_stop[idx] - c.feat_start[idx]
    bounds = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    rows = np.concatenate([np.arange(a, b) for a, b in zip(c.feat_start[idx], c.feat_stop[idx])]
                          + [np.zeros(0, np.int64)]).astype(np.int64)
    fields["feat_start"] = bounds[:-1].copy()
    fields["feat_stop"] = bounds[1:].copy()
    return Contacts(**fields), Features(ftype=feats.ftype[rows].copy(), findex=feats.findex[rows].copy())


def records(c):
    """The contact fields as strided views of one float and one integer record per group."""
    from dembox.model import Contacts
    floats = [n for n in Contacts._fields if getattr(c, n).dtype == np.float64]
    ints = [n for n in Contacts._fields if getattr(c, n).dtype != np.float64]
    width = sum(1 if getattr(c, n).ndim == 1 else getattr(c, n).shape[1] for n in floats)
    rec_f = np.zeros((c.body_i.shape[0], width))
    rec_i = np.zeros((c.body_i.shape[0], len(ints)), np.int64)
    views, col = {}, 0
    for n in floats:
        a = getattr(c, n)
        w = 1 if a.ndim == 1 else a.shape[1]
        if w == 1:
            rec_f[:, col] = a
            views[n] = rec_f[:, col]
        else:
            rec_f[:, col:col + w] = a
            views[n] = rec_f[:, col:col + w]
        col += w
    for k, n in enumerate(ints):
        rec_i[:, k] = getattr(c, n)
        views[n] = rec_i[:, k]
    return Contacts(**views)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_file")
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--repeat", type=int, default=7)
    a = p.parse_args(argv)
    import numba

    from dembox.engine.detection import SIDE_EDGE_EDGE
    from dembox.engine.history import odometer_limit  # noqa: F401  (the same pad as the step)
    from profile_checkpoint import load

    numba.set_num_threads(1)
    sim, _ = load(a.run_file)
    sim.advance(a.steps)
    geo, st, c, feats, law = sim.model.geometry, sim.state, sim.contacts_, sim.features, sim.law
    n = sim.model.nfree
    limit = np.repeat(sim.pairs.travel, np.diff(sim.pairs.start)) * (1.0 + 1e-12) + 1e-15
    evaluated = ~(c.gap_ref > limit)
    touching = c.kind != 0
    edge = c.side == SIDE_EDGE_EDGE
    classes = {"touching vertex": touching & ~edge, "touching edge-edge": touching & edge,
               "within reach vertex": evaluated & ~touching & ~edge,
               "within reach edge-edge": evaluated & ~touching & edge}
    print(f"{a.run_file}: t = {sim.time:.6g} s, {n} free bodies, {c.body_i.shape[0] / n:.1f} groups per body, "
          f"{evaluated.sum() / n:.2f} evaluated per step")
    geometry, reads, full = kernels()
    one = np.flatnonzero(touching)[:1].astype(np.int64)
    geometry(geo, st, c, feats, one)
    reads(st, c, one)
    full(geo, law, st, c, feats, sim.step_params(), sim.travel, sim.flags, one)

    def median_ns(fn, args, count):
        walls = []
        for _ in range(a.repeat):
            t0 = time.perf_counter()
            fn(*args)
            walls.append(time.perf_counter() - t0)
        return 1e9 * statistics.median(walls) / max(1, count)

    packed = records(c)
    print(f"{'ns per group (1 thread)':28s} {'per body':>8s} | {'geometry':>26s} | {'reads':>26s} | {'full':>26s}")
    print(f"{'':28s} {'':8s} | {'in place  records  compact':>26s} | {'in place  records  compact':>26s} | "
          f"{'in place  records  compact':>26s}")
    for name, mask in classes.items():
        idx = np.flatnonzero(mask).astype(np.int64)
        if idx.size == 0:
            continue
        dense_c, dense_f = compacted(c, feats, idx)
        dense_idx = np.arange(idx.size, dtype=np.int64)
        cells = []
        for kernel in ("geometry", "reads", "full"):
            row = []
            for cc, ff, ii in ((c, feats, idx), (packed, feats, idx), (dense_c, dense_f, dense_idx)):
                if kernel == "geometry":
                    row.append(median_ns(geometry, (geo, st, cc, ff, ii), idx.size))
                elif kernel == "reads":
                    row.append(median_ns(reads, (st, cc, ii), idx.size))
                else:
                    row.append(median_ns(full, (geo, law, st, cc, ff, sim.step_params(), sim.travel, sim.flags, ii), idx.size))
            cells.append(" ".join(f"{x:8.0f}" for x in row))
        print(f"{name:28s} {idx.size / n:8.2f} | " + " | ".join(cells))


if __name__ == "__main__":
    main()
