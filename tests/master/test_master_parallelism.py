"""Jacobi steps of the two servers overlap in time; Gauss-Seidel steps do not.

Servers in their own processes, each sleeping 50 ms in every step (a solver
with real cost; sleep needs no CPU, so the 2-core CI box cannot serialise
it). Each server reports wall_start/wall_end (its time.time() around the
solver's work) in the step statistics; both run on this host, so the clocks
are the same. Jacobi sends both requests before waiting (~0.1 ms apart), so
the two 50 ms intervals overlap by ~50 ms; Gauss-Seidel starts the second
only after the first replied, so the intervals are disjoint and ordered.
"""

from __future__ import annotations

import numpy as np
import pytest
from master_servers import VARIANT_ARGV, server_pair
from railcosim.master.config import CosimConfig
from railcosim.master.cosimulation import Cosimulation
from railcosim.master.schemes import SCHEMES

DELAY = 0.05
N_STEPS = 4


@pytest.fixture(scope="module")
def slow_servers():
    argv = [*VARIANT_ARGV, "--step-delay", str(DELAY)]
    with server_pair(argv, argv) as (eps, _):
        yield eps


def intervals(slow_servers, scheme, first="upper"):
    cfg = CosimConfig(t_end=N_STEPS * 1e-3, H=1e-3, scheme=scheme, first=first)
    rec = Cosimulation(cfg, slow_servers, progress=False).run().record
    return {
        r: np.stack([rec.stat(r, "wall_start"), rec.stat(r, "wall_end")], axis=1)
        for r in ("upper", "lower")
    }


@pytest.mark.parametrize("scheme", sorted(SCHEMES))
def test_overlap_matches_the_scheme(slow_servers, scheme):
    iv = intervals(slow_servers, scheme)
    up, lo = iv["upper"], iv["lower"]
    assert np.all(up[:, 1] - up[:, 0] >= DELAY * 0.9)  # the work really took DELAY
    overlap = np.minimum(up[:, 1], lo[:, 1]) - np.maximum(up[:, 0], lo[:, 0])
    if SCHEMES[scheme].PARALLEL:
        # most of the 50 ms shared in every step (> 25 ms leaves room for scheduling)
        assert np.all(overlap > DELAY / 2), overlap
    else:
        assert np.all(overlap < 0), overlap
        assert np.all(up[:, 1] <= lo[:, 0])  # upper (the default first) finished first
        assert np.all(lo[:-1, 1] <= up[1:, 0])  # and the next step waits for the lower


def test_gauss_seidel_lower_first(slow_servers):
    iv = intervals(slow_servers, "gauss-seidel", first="lower")
    assert np.all(iv["lower"][:, 1] <= iv["upper"][:, 0])
