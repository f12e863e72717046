"""``python -m railcosim.oscillator_server --bind tcp://127.0.0.1:5601``

Beyond loopback: CURVE keys, or --insecure.
"""

from .cli import serve_command

if __name__ == "__main__":
    serve_command(prog_name="python -m railcosim.oscillator_server")
