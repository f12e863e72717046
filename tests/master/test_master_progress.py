"""The progress bar: ETA from the elapsed rate, silent when not on a terminal."""

from __future__ import annotations

import io

from railcosim.master.progress import ProgressBar


class Tty(io.StringIO):
    def isatty(self):
        return True


def test_render_eta_from_rate():
    bar = ProgressBar(100, label="run", stream=io.StringIO(), enabled=True)
    line = bar.render(25, now=bar._start + 10.0)  # 25 steps in 10 s -> 75 left = 30 s
    assert "25/100" in line and "25.0%" in line and "elapsed 00:10" in line
    assert "ETA 00:30" in line
    assert bar.render(0, now=bar._start + 1.0).endswith("ETA --:--")


def test_off_when_not_a_terminal_on_when_tty():
    quiet = io.StringIO()
    bar = ProgressBar(10, stream=quiet)
    bar.update(5)
    bar.close()
    assert quiet.getvalue() == ""
    tty = Tty()
    bar = ProgressBar(10, stream=tty, interval=0.0)
    bar.update(5)
    bar.update(10)
    bar.close()
    assert "10/10" in tty.getvalue() and tty.getvalue().endswith("\n")
