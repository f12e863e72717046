"""``python -m railcosim.oscillator_server --bind tcp://*:5601``."""

from .cli import serve_command

if __name__ == "__main__":
    serve_command(prog_name="python -m railcosim.oscillator_server")
