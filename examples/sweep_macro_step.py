"""PPV at one distance from the track against the macro step, scripted with railcosim's API.

    python examples/sweep_macro_step.py [SCENARIO] [--distance 6] [-H 2e-3 -H 1e-3 ...]
        [--coupling x-t] [--scheme gauss-seidel] [--out-dir results/sweep] [--overwrite]

Each macro step is one ``railcosim.run`` (the servers spawned and stopped, one results
file each, the statistics the command line stores); the table printed gives the PPV
(max |v_z|, paper Eq. 6b) at ``--distance`` and its change from the next coarser
step. Halving H should shrink that change: the non-iterative zeroth-order-hold coupling
converges at first order in H.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import railcosim

DEFAULT_SCENARIO = Path(__file__).resolve().parents[1] / "scenarios" / "ci.toml"


@dataclass(frozen=True)
class SweepPoint:
    macro_step: float  # s
    ppv: float  # m/s, at the requested distance
    status: str
    path: Path


def ppv_at(results: railcosim.Results, distance: float) -> float:
    """The run's PPV (/statistics/ppv_z, m/s) at the receiver ``distance`` m from the track."""
    d = np.asarray(results.statistics["receiver_distance"])
    hit = np.flatnonzero(np.isclose(d, distance, rtol=0, atol=1e-9))
    if hit.size != 1:
        raise ValueError(f"no receiver at {distance:g} m; the scenario's are {d.tolist()} m")
    return float(results.statistics["ppv_z"][hit[0]])


def sweep(scenario: str | Path, macro_steps: list[float], distance: float, out_dir: Path,
          **overrides: object) -> list[SweepPoint]:
    """One run per macro step (coarsest first); ``overrides`` go to every ``railcosim.run``."""
    sc = railcosim.load_scenario(scenario)
    known = sc.outputs.receiver_distances
    if not any(abs(d - distance) <= 1e-9 for d in known):
        raise ValueError(f"no receiver at {distance:g} m; the scenario's are {list(known)} m")
    points = []
    for H in sorted(macro_steps, reverse=True):
        res = railcosim.run(sc, macro_step=H, out=out_dir / f"{sc.name}-H{H:g}.h5",
                            **overrides)
        points.append(SweepPoint(H, ppv_at(res, distance), res.status, res.path))
    return points


def format_table(points: list[SweepPoint], distance: float) -> str:
    lines = [f"{'H (s)':>9}  {f'PPV at {distance:g} m (mm/s)':>22}  {'change (mm/s)':>14}  status"]
    for i, p in enumerate(points):
        change = "" if i == 0 else f"{(p.ppv - points[i - 1].ppv) * 1e3:+14.4f}"
        lines.append(f"{p.macro_step:9.3g}  {p.ppv * 1e3:22.4f}  {change:>14}  {p.status}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", nargs="?", default=str(DEFAULT_SCENARIO))
    ap.add_argument("--distance", type=float, default=6.0, help="m from the track centre line")
    ap.add_argument("-H", "--macro-step", dest="macro_steps", type=float, action="append",
                    help="s (repeatable) [default: 2e-3, 1e-3, 5e-4]")
    ap.add_argument("--coupling", choices=["x-t", "x-x"], default=None)
    ap.add_argument("--scheme", choices=["jacobi", "gauss-seidel"], default=None)
    ap.add_argument("--out-dir", type=Path, default=Path("results/sweep"))
    ap.add_argument("--overwrite", action="store_true",
                    help="replace results files of an earlier sweep [default: refuse them]")
    args = ap.parse_args(argv)
    try:
        points = sweep(args.scenario, args.macro_steps or [2e-3, 1e-3, 5e-4], args.distance,
                       args.out_dir, coupling=args.coupling, scheme=args.scheme,
                       overwrite=args.overwrite)
    except (railcosim.ScenarioError, railcosim.ResultsFileError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(format_table(points, args.distance))
    return 0


if __name__ == "__main__":
    sys.exit(main())
