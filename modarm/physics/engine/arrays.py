"""Array helpers of the numerics' set-up.

:func:`unique` is ``numpy.unique`` for a 1-D array without the options: the same sorted
distinct values, but numpy's own reads ``numpy.ma`` (to refuse masked arrays), and the
first such call imports the masked-array package, which no modarm command needs
otherwise (every command builds an assembly, whose set-up asks for distinct values).
"""
from __future__ import annotations

import numpy as np


def unique(a) -> np.ndarray:
    """The sorted distinct values of ``a`` (flattened), as ``np.unique(a)``: NaNs, where
    there are any, collapse to one at the end as ``np.unique`` (equal_nan) does."""
    a = np.sort(np.asarray(a).ravel())
    if a.size == 0:
        return a
    keep = np.empty(a.size, bool)
    keep[0] = True
    np.not_equal(a[1:], a[:-1], out=keep[1:])
    if a.dtype.kind in "fc" and np.isnan(a[-1]):
        first = np.searchsorted(a, a[-1], side="left") if not np.isnan(a[0]) else 0
        keep[first + 1:] = False
    return a[keep]


__all__ = ["unique"]
