"""``python -m railcosim.soil_server --bind tcp://*:5602``."""

from .cli import serve_command

if __name__ == "__main__":
    serve_command(prog_name="python -m railcosim.soil_server")
