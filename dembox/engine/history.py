"""Force history across a Verlet-list rebuild: the groups kept (same identity) carry their
history and, where it still holds, their gap bound; the dropped ones book their energy.
"""
import math

import numpy as np
from numba import njit, prange

from .arrays import lower_bound
from .contact_law import E_ADDED_HANDOVER_BB, E_DISS_FRICTION_BB, E_DISS_NORMAL_BB, energy_slot, opening_energy
from .detection import FEATURE_EDGE, FEATURE_FACE, SIDE_EDGE_EDGE


@njit(cache=True, _nrt=False)
def _less(ai, aj, ak, bi, bj, bk):
    if ai != bi:
        return ai < bi
    if aj != bj:
        return aj < bj
    return ak < bk


@njit(cache=True, _nrt=False, inline='always')
def odometer_limit(travel):
    """A pair odometer reading (m) padded for the rounding of its sums: a gap bound
    above it proves the group apart (loop._apart_limit)."""
    return travel * (1.0 + 1.0e-12) + 1.0e-15


@njit(cache=True, _nrt=False, inline='always')
def _feature_rank(ftype, findex):
    """The order of a group's listed features (_vertex_groups: faces, edges, vertices,
    each by increasing shape-table index)."""
    rank = 0 if ftype == FEATURE_FACE else (1 if ftype == FEATURE_EDGE else 2)
    return rank * (1 << 40) + findex


@njit(cache=True, _nrt=False, inline='always')
def _features_within(new_feats, n_start, n_stop, old_feats, o_start, o_stop):
    """Whether every feature of a new group's list is in the old group's list (both in
    _feature_rank order): the old gap bound then holds for the new list too (the
    distance to fewer features can only be larger)."""
    q = o_start
    for f in range(n_start, n_stop):
        r = _feature_rank(new_feats.ftype[f], new_feats.findex[f])
        while q < o_stop and _feature_rank(old_feats.ftype[q], old_feats.findex[q]) < r:
            q += 1
        if q == o_stop or _feature_rank(old_feats.ftype[q], old_feats.findex[q]) != r:
            return False
        q += 1
    return True


#: new groups per chunk of the history transfer (a chunk starts at a body's first group)
TRANSFER_CHUNK = 32768


@njit(cache=True, _nrt=False)
def _transfer_chunk(k, n_chunks, chunk, nbody, old, n_old, new, old_feats, new_feats, old_block_start,
                    old_block_travel, new_hot, retired):
    """Chunk k of transfer_history: the new groups of bodies [b0, b1) (b0 the body of
    the chunk's first nominal group, its groups from the body's first on) and the old
    groups of the same bodies."""
    n_new = new.body_i.shape[0]
    c0 = 0
    b0 = 0
    if k > 0:
        b0 = new.body_i[min(k * chunk, n_new - 1)]
        c0 = lower_bound(new.body_i, b0, 0, n_new)
    b1 = nbody
    c1 = n_new
    if k + 1 < n_chunks:
        b1 = new.body_i[min((k + 1) * chunk, n_new - 1)]
        c1 = lower_bound(new.body_i, b1, 0, n_new)
    if b1 <= b0:
        return                          # (one body's groups span the chunk: the chunk of b0 has them)
    p = lower_bound(old.body_i, b0, 0, n_old)
    p_end = lower_bound(old.body_i, b1, p, n_old)
    # the old block of p
    lo, hi = 0, max(0, old_block_start.shape[0] - 2)
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if old_block_start[mid] <= p:
            lo = mid
        else:
            hi = mid - 1
    block = lo
    for c in range(c0, c1):
        while p < p_end and _less(old.body_i[p], old.body_j[p], old.key[p],
                                  new.body_i[c], new.body_j[c], new.key[c]):
            retired[p] = 1
            p += 1
        new_hot[c] = 0
        new.gap_ref[c] = -math.inf
        if (p < p_end and old.body_i[p] == new.body_i[c] and old.body_j[p] == new.body_j[c]
                and old.key[p] == new.key[c]):
            retired[p] = 0
            if old.kind[p] != 0 or old.gap_ref[p] == -math.inf:
                new_hot[c] = 1
            if old.gap_ref[p] > -math.inf:
                while old_block_start[block + 1] <= p:
                    block += 1
                margin = old.gap_ref[p] - odometer_limit(old_block_travel[block])
                if margin > 0.0 and (new.side[c] == SIDE_EDGE_EDGE or _features_within(
                        new_feats, new.feat_start[c], new.feat_stop[c],
                        old_feats, old.feat_start[p], old.feat_stop[p])):
                    new.gap_ref[c] = margin
            new.kind[c] = old.kind[p]
            new.fn[c] = old.fn[p]
            new.fn_applied[c] = old.fn_applied[p]
            new.overlap[c] = old.overlap[p]
            new.overlap_prev[c] = old.overlap_prev[p]
            new.diss_normal[c] = old.diss_normal[p]
            new.diss_friction[c] = old.diss_friction[p]
            new.added_handover[c] = old.added_handover[p]
            new.material[c] = old.material[p]
            for d in range(3):
                new.ft[c, d] = old.ft[p, d]
                new.point[c, d] = old.point[p, d]
                new.normal[c, d] = old.normal[p, d]
                new.force[c, d] = old.force[p, d]
            p += 1
        else:
            new.kind[c] = 0
            new.fn[c] = 0.0
            new.fn_applied[c] = 0.0
            new.overlap[c] = 0.0
            new.overlap_prev[c] = 0.0
            new.diss_normal[c] = 0.0
            new.diss_friction[c] = 0.0
            new.added_handover[c] = 0.0
            new.material[c] = -1
            for d in range(3):
                new.ft[c, d] = 0.0
                new.point[c, d] = 0.0
                new.normal[c, d] = 0.0
                new.force[c, d] = 0.0
    while p < p_end:
        retired[p] = 1
        p += 1


@njit(cache=True, parallel=True, _nrt=False)
def _transfer_parallel(old, n_old, new, law, geo, energy, old_feats, new_feats, old_block_start, old_block_travel,
                       new_hot, retired, chunk):
    n_new = new.body_i.shape[0]
    n_chunks = max(1, (n_new + chunk - 1) // chunk)
    for k in prange(n_chunks):
        _transfer_chunk(np.int64(k), n_chunks, chunk, geo.radius.shape[0], old, n_old, new, old_feats, new_feats,
                        old_block_start, old_block_travel, new_hot, retired)
    lost = 0
    for p in range(n_old):
        if retired[p] != 0:
            lost += _retire(old, p, law, geo, energy)
    return lost


def transfer_history(old, n_old, new, law, geo, energy, old_feats, new_feats, old_block_start, old_block_travel,
                     new_hot, retired, parallel, chunk=TRANSFER_CHUNK):
    """Copy the force history of groups kept across a rebuild (same (i, j, key)), and
    their gap bounds (loop._apart_limit) where these still hold; every history field of
    the other new groups is set to no history (new may come from np.empty but for its
    identity fields: body_i, body_j, key, side, vertex, other, feat_start, feat_stop).

    Both lists are sorted by (i, j, key).  The cumulative dissipation and added
    energy of the groups that disappear move to the global accumulators (contact_law.E_*;
    elastic energy a dropped group still held, if any, counts as dissipated).

    Gap bounds: an apart group kept, with gap_ref proven against its pair block's
    odometer P (old_block_start, old_block_travel: the old model.Pairs), had at the
    rebuild at least the margin gap_ref - P left; the new pair odometers restart
    from 0, so that margin (less the rounding pad of the limit) is its new gap_ref.
    It holds for an edge-edge group (the same two edges) and for a vertex group
    whose new feature list is within the old one; the other groups get -inf (not
    known: evaluated at the next step).

    new_hot[c] is set to 1 for the kept groups that were evaluated at the last step
    and not found apart (touching, or within reach: gap_ref -inf with skipping on; the
    groups that the next steps will evaluate too), 0 for the others (Simulation, "hot
    groups": where a group is kept changes the work, never the results).

    In chunks of about `chunk` new groups that start at a body's first group (each
    merges with the old groups of the same bodies), in threads (parallel) or in turn (a
    serial scene); the groups dropped are marked in retired (scratch, one entry per old
    group) and then booked one by one in order (the same sums, bit for bit, as a serial
    merge, whatever the threads).

    Returns how many of the dropped groups were touching with an overlap beyond
    r_i + r_j: deep contacts whose features left the lists (a touching contact of
    overlap below r_i + r_j always keeps its group; a support taken out of the scene
    drops its contacts too)."""
    if parallel:
        return _transfer_parallel(old, n_old, new, law, geo, energy, old_feats, new_feats, old_block_start,
                                  old_block_travel, new_hot, retired, chunk)
    # a serial scene (a few chunks): the chunks in turn from here, no kernel of its own
    n_new = new.body_i.shape[0]
    n_chunks = max(1, (n_new + chunk - 1) // chunk)
    for k in range(n_chunks):
        _transfer_chunk(k, n_chunks, chunk, geo.radius.shape[0], old, n_old, new, old_feats, new_feats,
                        old_block_start, old_block_travel, new_hot, retired)
    lost = 0
    for p in np.flatnonzero(retired[:n_old]):
        lost += _retire(old, p, law, geo, energy)
    return lost


@njit(cache=True, _nrt=False)
def _retire(old, p, law, geo, energy):
    """Book the energies of the dropped group p into the run-wide accumulators
    (contact_law.E_*): its cumulative dissipation and added energy, and, if it was
    touching, the elastic energy it still held as dissipated (contact_law.opening_energy).
    Returns 1 for a touching group deeper than r_i + r_j (a deep contact lost), else 0."""
    support = old.body_j[p] >= geo.nfree
    normal = old.diss_normal[p]
    friction = old.diss_friction[p]
    deep = 0
    if old.kind[p] != 0:
        if old.overlap[p] > geo.radius[old.body_i[p]] + geo.radius[old.body_j[p]]:
            deep = 1
        mi = geo.material[old.body_i[p]]
        mj = geo.material[old.body_j[p]] if old.material[p] < 0 else old.material[p]
        elastic_n, elastic_t = opening_energy(old.overlap[p], old.ft[p, 0], old.ft[p, 1], old.ft[p, 2],
                                              law.kn[mi, mj], law.en2[mi, mj], law.kt[mi, mj])
        normal += elastic_n
        friction += elastic_t
    energy[energy_slot(E_DISS_NORMAL_BB, support)] += normal
    energy[energy_slot(E_DISS_FRICTION_BB, support)] += friction
    energy[energy_slot(E_ADDED_HANDOVER_BB, support)] += old.added_handover[p]
    return deep
