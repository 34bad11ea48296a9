"""Small array kernels shared by the engine's modules."""
from numba import njit


@njit(cache=True, _nrt=False, inline='always')
def lower_bound(sorted_keys, key, lo, hi):
    """The first index in lo:hi whose key is >= key (sorted_keys sorted in lo:hi)."""
    while lo < hi:
        mid = (lo + hi) // 2
        if sorted_keys[mid] < key:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True, _nrt=False, inline="always")
def write_group(out_g, g, i, j, key, side, vertex, other, feat_start, feat_stop):
    """Contact group g's identity, into the rows of out_g (groups.GROUP_ROWS)."""
    out_g[0, g] = i
    out_g[1, g] = j
    out_g[2, g] = key
    out_g[3, g] = side
    out_g[4, g] = vertex
    out_g[5, g] = other
    out_g[6, g] = feat_start
    out_g[7, g] = feat_stop
