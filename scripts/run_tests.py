#!/usr/bin/env python3
"""Run the test suite in its own environment: ``python3 scripts/run_tests.py [pytest args]``.

Creates .venv if needed, installs ``.[dev]`` into it, then runs pytest with
the given arguments (default: the suite as configured in pyproject.toml,
slow paper-scale tests excluded). Exits with pytest's status.
"""

from __future__ import annotations

import sys

from _env import ensure_env, run

if __name__ == "__main__":
    python = ensure_env("dev")
    sys.exit(run([str(python), "-m", "pytest", *sys.argv[1:]]))
