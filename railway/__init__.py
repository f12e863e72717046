"""The railway application: the paper's study composed from the engine and the bundled solvers.

Scenario files (:mod:`.scenario`), one run (:mod:`.run_command`), the study matrix
(:mod:`.study`), PPV and indicators (:mod:`.ppv`, :mod:`.indicators`), figures
(:mod:`.figures`, :mod:`.plots`), the run report, the comparison with references and
the ``railcosim`` command line (:mod:`.cli`). Unlike the engine (:mod:`railcosim.master`),
this package may import the physics packages openly.
"""
