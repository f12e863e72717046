"""Lysmer-Kuhlemeyer dashpots: reflections from a small box against a reflection-free reference.

The same zero-impulse smooth pulse load (5 cycles of 20 Hz content at most,
c_s*T = 10 m) on (a) a 12 x 14 x 12 m quarter box with dashpots on the far faces
and bottom, (b) the same box with free faces, (c) a box large enough that no
reflection reaches the receivers before t_end = 0.15 s. Reflections are
measured on the vertical velocity (the PPV quantity) as max |v_a - v_c| over
the window relative to the direct peak max |v_c|. Measured: 2.7 % at 2.5 m and
6.2 % at 5 m with dashpots, 22 % and 30 % with free faces. Bound: 10 % (the
issue's 5-10 %), and at least 3x below the free box.
"""

from __future__ import annotations

import numpy as np

from .lamb_case import C_P, run_lamb

H_ELEM = 0.5
T_PULSE = 0.05
DIST = (2.5, 5.0)
T_END = 0.15


def _velocity(run):
    return np.diff(run.uz, axis=0)


def test_dashpots_absorb():
    path = C_P * T_END
    big = (0.5 * path + H_ELEM, 0.5 * (path + max(DIST)) + H_ELEM, 0.5 * path + H_ELEM)
    small = (12.0, 14.0, 12.0)
    kw = {"distances": DIST, "T_pulse": T_PULSE, "t_end": T_END, "load": "ricker"}
    ref = _velocity(run_lamb("explicit", H_ELEM, box=big, boundary="free", **kw))
    absorbing = _velocity(run_lamb("explicit", H_ELEM, box=small, boundary="absorbing", **kw))
    free = _velocity(run_lamb("explicit", H_ELEM, box=small, boundary="free", **kw))
    peak = np.abs(ref).max(axis=0)
    refl_abs = np.abs(absorbing - ref).max(axis=0) / peak
    refl_free = np.abs(free - ref).max(axis=0) / peak
    print(f"reflection / direct peak: dashpots {refl_abs}, free faces {refl_free}")
    assert np.all(refl_abs < 0.10)
    assert np.all(refl_free > 3.0 * refl_abs)
