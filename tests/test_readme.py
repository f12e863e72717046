"""The README's Python snippet runs as written (from a scratch directory, the scenario
path pointing at the repository's), and does what it says."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S)


def test_the_readme_python_api_snippet_runs(tmp_path):
    (block,) = _python_blocks()
    code = block.replace('"scenarios/ci.toml"', repr(str(ROOT / "scenarios" / "ci.toml")))
    code = code.replace('["python", "-m"', '[sys.executable, "-m"')
    script = tmp_path / "snippet.py"
    script.write_text("import sys\n" + code)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    proc = subprocess.run([sys.executable, str(script)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "1000 macro steps" in proc.stdout
    assert (tmp_path / "ci.h5").exists() and (tmp_path / "oscillator.h5").exists()
