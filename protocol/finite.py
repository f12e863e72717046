"""``all_finite``: is a floating array free of NaN and infinity? Cheaply.

Every step request and reply is checked for non-finite values several times
(the runtime's admission, the Solver contract's input and output checks).
``np.isfinite(a).all()`` makes a boolean temporary and a second reduction;
for a float64 array of up to :data:`DOT_LIMIT` elements one BLAS dot product
with zeros decides the common case instead: ``0 * x`` is 0 for every finite
``x`` and NaN for a NaN or an infinity, so the product is exactly 0 if and
only if every element is finite (it cannot overflow). Anything else (another
dtype, a larger array, a product that is not 0) takes the exact test, so the
answer is always exactly ``np.isfinite(a).all()``.

An infinity makes the dot product raise the floating-point "invalid" flag,
so numpy warns once per process ("invalid value encountered in dot") just
before the array is reported non-finite, as it must be: only data that is
rejected anyway (an input refused with NON_FINITE, an output reported as a
divergence) can cause it.

Large arrays take the exact test directly: BLAS may hand a long dot product
to worker threads, which would compete with the solvers for the cores.
Measured on the development VM (2026-12-17, 162 floats): 1.5 us against
2.4 us, and several times that in a live server (docs/performance.md §7).
"""

from __future__ import annotations

import numpy as np

__all__ = ["DOT_LIMIT", "all_finite"]

#: Up to this many elements the dot-product test is used (single-threaded in BLAS).
DOT_LIMIT = 4096

_F8 = np.dtype(np.float64)
_ZEROS = np.zeros(DOT_LIMIT)
_ZEROS.flags.writeable = False


def all_finite(a: np.ndarray) -> bool:
    """True when the floating-point array ``a`` holds no NaN and no infinity."""
    if a.dtype is _F8 and a.size <= DOT_LIMIT:
        flat = a.reshape(-1)
        if flat.dot(_ZEROS[: flat.size]) == 0.0:
            return True
    return bool(np.isfinite(a).all())
