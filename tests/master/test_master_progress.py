"""The progress display: ETA from the elapsed rate, lines that fit the terminal, set-up
phases, a board of lines; silent when not on a terminal; real pseudo-terminals of 80 and
120 columns."""

from __future__ import annotations

import fcntl
import io
import os
import pty
import re
import select
import struct
import subprocess
import sys
import termios
import time

import pytest
from railcosim.master.progress import ProgressBar, ProgressBoard, fit, format_duration

ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")


class Tty(io.StringIO):
    def isatty(self):
        return True


def visible(text: str) -> str:
    return ANSI.sub("", text).replace("\r", "")


def test_render_eta_from_rate():
    bar = ProgressBar(100, label="run", stream=io.StringIO(), enabled=True, columns=200)
    line = bar.render(25, now=bar._start + 10.0)  # 25 steps in 10 s -> 75 left = 30 s
    assert "25/100 steps" in line and " 25%" in line and "elapsed 00:10" in line
    assert "ETA 00:30" in line and "[#######-" in line
    assert bar.render(0, now=bar._start + 1.0).endswith("ETA --:--")
    assert bar.render(100, now=bar._start + 40.0).endswith("done")
    assert format_duration(3725) == "1:02:05" and format_duration(float("nan")) == "--:--"


@pytest.mark.parametrize("columns", [40, 60, 80, 120, 200])
def test_every_line_fits_the_width_and_keeps_percent_and_eta(columns):
    bar = ProgressBar(240_000, label="Gauss-Seidel X-T, order 2, iqn-ils", stream=Tty(),
                      enabled=True, columns=columns)
    bar.note = "stable so far, growing 3.2 %/s"
    for done in (0, 1, 1234, 120_000, 240_000):
        line = bar.render(done, now=bar._start + 77.0)
        assert len(line) <= columns - 1, (columns, line)
        assert "%" in line and ("ETA" in line or " done" in line), line
    wide = bar.render(1234, now=bar._start + 77.0)
    if columns >= 200:  # nothing dropped when there is room
        assert "1234/240000 steps" in wide and "growing 3.2 %/s" in wide
    if columns <= 60:  # the least needed parts go first: the count, then the clock
        assert "1234/240000" not in wide


def test_fit_drops_by_priority_then_narrows_the_bar_then_cuts():
    parts = [(1, "label"), (0, "50%"), (3, "count"), (2, "note")]
    assert fit(parts, 200, bar=(1, 0.5)) == "label [" + "#" * 15 + "-" * 15 + "] 50% count note"
    assert "count" not in fit(parts, 48, bar=(1, 0.5))  # priority 3 first
    narrowed = fit(parts, 30, bar=(1, 0.5))  # the bar gives way before the label does
    assert re.fullmatch(r"label \[#+-+\] 50%", narrowed) and len(narrowed) == 29, narrowed
    assert fit(parts, 20, bar=(1, 0.5)) == "[#####-----] 50%"  # then the label goes
    cut = fit([(0, "x" * 100)], 20)
    assert len(cut) == 19 and cut.endswith("…")


def test_off_when_not_a_terminal_on_when_tty():
    quiet = io.StringIO()
    bar = ProgressBar(10, stream=quiet)
    bar.phase("configuring soil")
    bar.update(5)
    bar.close()
    assert quiet.getvalue() == ""
    tty = Tty()
    bar = ProgressBar(10, stream=tty, interval=0.0, columns=100)
    bar.update(5)
    bar.update(10)
    bar.close()
    bar.close()  # once only
    assert "10/10" in tty.getvalue() and tty.getvalue().endswith("\n")
    assert tty.getvalue().count("\n") == 1


def test_phases_show_what_set_up_does_with_a_clock_until_the_first_step():
    tty = Tty()
    bar = ProgressBar(10, label="Jacobi X-X, order 0", stream=tty, interval=0.0, columns=100)
    bar.phase("configuring soil")
    time.sleep(1.3)  # the clock is redrawn every second
    shown = visible(tty.getvalue())
    assert shown.count("configuring soil …") >= 2 and "00:01" in shown
    bar.update(1)
    n = len(tty.getvalue())
    time.sleep(1.2)  # the phase's clock stopped with the first step
    assert len(tty.getvalue()) == n
    bar.phase("too late")  # a phase after the first step is not shown
    bar.close()
    assert "too late" not in tty.getvalue()


def test_a_run_stopped_in_set_up_leaves_its_phase_on_a_line_of_its_own():
    tty = Tty()
    bar = ProgressBar(10, stream=tty, columns=80)
    bar.phase("starting the vehicle and soil servers")
    bar.close()
    assert visible(tty.getvalue()).endswith("starting the vehicle and soil servers … 00:00\n")


def test_board_redraws_its_block_in_place_and_prints_above_it():
    tty = Tty()
    board = ProgressBoard(stream=tty, columns=30, interval=0.0)
    board.draw(["study [##--] 1/4 runs", "  run-a running 00:03", "  run-b " + "x" * 40])
    board.draw(["study [###-] 2/4 runs", "  run-b running 00:09"])
    board.print("  run-a: done in 3.1 s")
    board.close()
    out = tty.getvalue()
    assert "\x1b[2A\x1b[J" in out  # up to the first of the three lines, then cleared
    assert all(len(ln) <= 29 for ln in re.split(r"\n|\x1b\[[0-9;]*[A-Za-z]|\r", out)), out
    # The two-line block erased (up one line, clear below), the permanent line, the block.
    assert out.endswith("\r\x1b[1A\x1b[J  run-a: done in 3.1 s\nstudy [###-] 2/4 runs\n"
                        "  run-b running 00:09\n"), repr(out)
    quiet = io.StringIO()
    board = ProgressBoard(stream=quiet)
    board.draw(["x"])
    board.print("y")
    board.close()
    assert quiet.getvalue() == ""


# ---- a real terminal ------------------------------------------------------------------------

_CHILD = r"""
import sys, time
from railcosim.master.progress import ProgressBar
bar = ProgressBar(400, label="Gauss-Seidel X-T, order 0, iqn-ils", interval=0.0)
bar.phase("configuring soil")
time.sleep(0.3)
for i in range(1, 401):
    bar.update(i, note="stable so far, growing 3.2 %/s")
    time.sleep(0.002)
bar.close()
"""


def _run_in_pty(columns: int, code: str) -> str:
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, columns, 0, 0))
    env = {k: v for k, v in os.environ.items() if k != "COLUMNS"}
    proc = subprocess.Popen([sys.executable, "-c", code], stdin=slave, stdout=slave,
                            stderr=slave, env=env, close_fds=True)
    os.close(slave)
    chunks = []
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        ready, _, _ = select.select([master], [], [], 0.5)
        if ready:
            try:
                data = os.read(master, 65536)
            except OSError:  # the child closed its end
                break
            if not data:
                break
            chunks.append(data)
        elif proc.poll() is not None:
            break
    proc.wait(timeout=10)
    os.close(master)
    assert proc.returncode == 0, b"".join(chunks).decode(errors="replace")
    return b"".join(chunks).decode()


@pytest.mark.parametrize("columns", [80, 120])
def test_under_a_pseudo_terminal_no_refresh_wraps(columns):
    out = _run_in_pty(columns, _CHILD)
    refreshes = [visible(r) for r in re.split(r"\r(?!\n)", out.replace("\r\n", "\n"))]
    drawn = [r.rstrip("\n") for r in refreshes if r.strip()]
    assert len(drawn) > 50
    assert max(len(r) for r in drawn) <= columns - 1, max(drawn, key=len)
    assert visible(out).count("\n") == 1  # one line in all: every refresh overwrote it
    assert "configuring soil" in drawn[0]
    assert " done" in drawn[-1] and "100%" in drawn[-1]


def test_a_log_record_goes_above_the_display_not_into_its_line():
    import logging

    from railcosim.master.progress import LiveLogHandler

    tty = Tty()
    handler = LiveLogHandler(tty)
    handler.setFormatter(logging.Formatter("%(levelname)s %(message)s"))
    log = logging.getLogger("test_progress_live")
    log.addHandler(handler)
    log.propagate = False
    try:
        bar = ProgressBar(10, label="run", stream=tty, interval=0.0, columns=60)
        bar.update(3)
        drawn = bar.render(3)
        log.warning("a server said something")
        out = tty.getvalue()
        # The line cleared, the record on a line of its own, the bar drawn again.
        assert out.endswith(f"\r\x1b[KWARNING a server said something\n\r{drawn}\x1b[K")
        bar.close()
        log.warning("after")  # no display any more: written as usual
        assert tty.getvalue().endswith("\nWARNING after\n")
    finally:
        log.removeHandler(handler)
