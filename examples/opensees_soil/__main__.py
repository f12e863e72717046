"""``python -m examples.opensees_soil --bind tcp://*:5602 --insecure``

From the repository root; --insecure: reachable from other hosts without CURVE keys.
"""

from .cli import serve_command

if __name__ == "__main__":
    serve_command(prog_name="python -m examples.opensees_soil")
