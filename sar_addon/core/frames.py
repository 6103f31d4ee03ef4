"""Frame numbers: which of them are among others, and runs of consecutive ones."""
import numpy as np


def among(a, b):
    """np.isin(a, b) for frame numbers, by a binary search: np.isin sorts both arrays, which on
    a curve's few dozen keys costs three times as much, and it runs several times per curve."""
    b = np.sort(np.asarray(b, dtype=np.float64).ravel())
    a = np.asarray(a)
    if not len(b):
        return np.zeros(a.shape, dtype=bool)
    return b[np.minimum(np.searchsorted(b, a), len(b) - 1)] == a


def consecutive_runs(gaps):
    """[(first, last)] of the runs of consecutive gap indices in sorted `gaps`."""
    runs = []
    for g in gaps:
        if runs and g == runs[-1][1] + 1:
            runs[-1][1] = g
        else:
            runs.append([g, g])
    return runs
