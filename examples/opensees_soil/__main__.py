"""``python -m examples.opensees_soil --bind tcp://*:5602`` (from the repository root)."""

from .cli import serve_command

if __name__ == "__main__":
    serve_command(prog_name="python -m examples.opensees_soil")
