"""railcosim: distributed co-simulation of railway ground-borne vibration.

Subpackages (each a top-level folder of the repository):

* :mod:`railcosim.protocol` — the wire contract (messages, codec, client, Solver base
  class, server runtime, conformance kit); no physics.
* :mod:`railcosim.master` — the generic co-simulation engine (coupling types, schemes,
  extrapolation, iteration, monitors, results writer); reaches solvers only through the
  protocol.
* :mod:`railcosim.railway` — the railway application: scenarios, study, PPV, figures,
  the ``railcosim`` command line.
* :mod:`railcosim.vehicle_server`, :mod:`railcosim.soil_server`,
  :mod:`railcosim.oscillator_server` — the bundled solvers;
  :mod:`railcosim.monolithic` — the monolithic reference.

Nothing is imported here eagerly: a third-party solver that imports
``railcosim.protocol`` loads neither the engine nor any physics.
"""

from __future__ import annotations

from importlib import metadata

try:
    __version__ = metadata.version("railcosim")
except metadata.PackageNotFoundError:  # a checkout that is not installed
    __version__ = "0+unknown"

#: The public API, loaded on first use (PEP 562): name -> module.
_API = {
    "run": "railcosim.railway.runs",
    "resume": "railcosim.railway.resume",
    "read_results": "railcosim.railway.results_reader",
    "Results": "railcosim.railway.results_reader",
    "load_scenario": "railcosim.railway.scenario",
    "Scenario": "railcosim.railway.scenario",
    "ScenarioError": "railcosim.railway.scenario",
    "World": "railcosim.master.world",
    "RunResult": "railcosim.master.cosimulation",
    "ResultsFileError": "railcosim.master.results",
    "RunInterrupted": "railcosim.master.interrupts",
}

__all__ = ["__version__", *sorted(_API)]


def __getattr__(name: str) -> object:
    module = _API.get(name)
    if module is None:
        raise AttributeError(f"module 'railcosim' has no attribute {name!r}")
    from importlib import import_module

    value = getattr(import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_API])
