"""``all_finite``: is a floating array free of NaN and infinity? Cheaply.

Every step request and reply is checked for non-finite values several times
(the runtime's admission, the Solver contract's input and output checks).
``np.isfinite(a).all()`` makes a boolean temporary and a second reduction;
for a float64 array of up to :data:`DOT_LIMIT` elements one BLAS dot product
with ones, i.e. the sum, decides the common case instead: a sum of finite
values is finite unless it overflows (beyond 1.8e308), and a NaN or an
infinity makes it NaN or infinite. When the sum is not finite the exact test
runs, so the answer is always exactly ``np.isfinite(a).all()``.

numpy warns (the floating-point flags BLAS raised) only where the sum itself
misbehaves: finite values that overflow it, or +inf and -inf in one array;
a single infinity or NaN raises no flag.

Large arrays take the exact test directly: BLAS may hand a long dot product
to worker threads, which would compete with the solvers for the cores.
For 162 floats the dot product takes about two thirds of the exact test's time in
a hot loop, and both take several times that in a live server (docs/performance.md,
"Per-message code runs cold").
"""

from __future__ import annotations

import numpy as np

__all__ = ["DOT_LIMIT", "all_finite"]

#: Up to this many elements the dot-product test is used (single-threaded in BLAS).
DOT_LIMIT = 4096

_F8 = np.dtype(np.float64)
_ONES = np.ones(DOT_LIMIT)
_ONES.flags.writeable = False


def all_finite(a: np.ndarray) -> bool:
    """True when the floating-point array ``a`` holds no NaN and no infinity."""
    if a.dtype is _F8 and a.size <= DOT_LIMIT:
        if a.size == 1:  # a scalar output (the vehicle has seven): no BLAS call needed
            x = a.item()
            return bool(x - x == 0.0)
        flat = a.reshape(-1)
        total = float(flat.dot(_ONES[: flat.size]))
        if total - total == 0.0:  # finite (inf - inf and nan - nan are nan)
            return True
    return bool(np.isfinite(a).all())
