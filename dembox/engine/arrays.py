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
