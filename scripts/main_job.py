#!/usr/bin/env python3
"""Run the main job in the project's own environment: ``python3 scripts/main_job.py [options]``.

Creates .venv if needed, installs the project into it, then runs the main
job. For now that is the two-mass oscillator demo: both oscillator servers
spawned locally, co-simulated over ZeroMQ, summary printed, results written
to results/. Options are those of ``railcosim oscillator`` (see --help).
"""

from __future__ import annotations

import sys

from _env import BIN, ensure_env, run

if __name__ == "__main__":
    ensure_env()
    sys.exit(run([str(BIN / "railcosim"), "oscillator", *sys.argv[1:]]))
