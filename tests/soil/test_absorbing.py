"""Lysmer-Kuhlemeyer dashpots: reflections from a small box against a reflection-free reference.

The same zero-impulse smooth pulse load (5 cycles of 20 Hz content at most,
c_s*T = 10 m) on (a) a 12 x 14 x 12 m quarter box with dashpots on the far faces
and bottom, (b) the same box with free faces, (c) a box large enough that no
reflection reaches the receivers before t_end = 0.15 s. Reflections are
measured on the vertical velocity (the PPV quantity) as max |v_a - v_c| over
the window relative to the direct peak max |v_c|. Measured: 2.7 % at 2.5 m and
6.2 % at 5 m with dashpots, 22 % and 30 % with free faces. Bound: 10 % (the
usual 5-10 % of viscous dashpots), and at least 3x below the free box.

Plane waves (plane_wave_case): the energy ratios of the P and SV waves that a plane P
or SV wave sends back from the dashpots, against Lysmer and Kuhlemeyer's theory for
a = b = 1 (derived and implemented in plane_wave_case, checked here by the free
surface's energy conservation, the normal-incidence closed form ((1 - a)/(1 + a))^2
and reciprocity between P-to-SV and SV-to-P conversion). At normal incidence the
theory reflects nothing and the model 4e-5 of the energy; at 45 and 60 deg (P) and
20 deg (SV) the model's ratios are the theory's (averaged over the packet's spectrum)
plus 0.0001 to 0.0023 at 20 elements per wavelength. Bound: 0.0015 + 15 % of the theory's
ratio, an order below what a wrong coefficient gives (c_s in place of c_p on the
normal component reflects 0.072 at normal incidence; half the tributary area 0.11).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from .lamb_case import C_P, run_lamb
from .plane_wave_case import MAT, reflection_fe, reflection_theory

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


def test_theory_conserves_energy_on_a_free_surface_and_is_reciprocal():
    for kind, angles in (("p", (0.0, 10.0, 30.0, 60.0, 80.0)), ("sv", (0.0, 10.0, 30.0))):
        for deg in angles:
            assert sum(reflection_theory(kind, math.radians(deg), a=0.0, b=0.0)) == (
                pytest.approx(1.0, abs=1e-12))
    for a in (0.5, 2.0):  # normal incidence: ((1 - a) / (1 + a))^2
        assert reflection_theory("p", 0.0, a=a)[0] == pytest.approx(((1 - a) / (1 + a)) ** 2)
        assert reflection_theory("sv", 0.0, b=a)[1] == pytest.approx(((1 - a) / (1 + a)) ** 2)
    assert reflection_theory("p", 0.0) == (0.0, 0.0)
    for deg in (20.0, 40.0, 60.0, 75.0):  # P -> SV at theta equals SV -> P at Snell's angle
        th = math.radians(deg)
        th_s = math.asin(MAT.c_s / MAT.c_p * math.sin(th))
        assert reflection_theory("p", th)[1] == pytest.approx(
            reflection_theory("sv", th_s)[0], rel=1e-10)
    with pytest.raises(ValueError, match="evanescent"):
        reflection_theory("sv", math.radians(40.0))


@pytest.mark.parametrize("kind,deg", [("p", 0.0), ("p", 45.0), ("p", 60.0), ("sv", 20.0)])
def test_plane_wave_reflection_is_lysmer_kuhlemeyer(kind, deg):
    fe, theory, _, _ = reflection_fe(kind, math.radians(deg))
    print(f"{kind} at {deg} deg: reflected (P, SV) energy {fe}, theory {theory}")
    for got, want in zip(fe, theory, strict=True):
        assert abs(got - want) < 0.0015 + 0.15 * want, (fe, theory)
    if deg == 0.0:
        assert theory == (0.0, 0.0) and sum(fe) < 1e-3
    else:
        assert sum(fe) > 0.5 * sum(theory) > 0.0
