"""Progress output that reads well wherever it goes: a live bar on a terminal, a few plain
lines in a log (``| tee run.log``), never past 100 %, each phase on its own."""

import io
import os
import pty
import re
import select
import subprocess
import sys

from qpdrake.sim.progress import Progress


def _drive(bar, times):
    for t in times:
        bar(t)
    bar.close()


def test_a_log_gets_one_plain_line_per_tenth_and_never_past_100_percent():
    log = io.StringIO()                      # not a terminal, like a pipe or a file
    bar = Progress(12.0, label="flight", stream=log)
    # Many small steps, and time running past the phase's end (a descent would do it).
    _drive(bar, [0.001 * k for k in range(15500)])
    text = log.getvalue()
    assert "\r" not in text
    lines = text.splitlines()
    assert len(lines) == 10, lines
    percents = [int(re.match(r"flight:\s+(\d+)%", line).group(1)) for line in lines]
    assert percents == list(range(10, 101, 10))
    assert "12.00 / 12.00 s" in lines[-1] and "15.49" not in text


def test_a_phase_that_ends_early_says_where_it_stopped():
    log = io.StringIO()
    bar = Progress(10.0, label="descent", start=20.0, stream=log)
    _drive(bar, [20.0 + 0.01 * k for k in range(350)])     # touchdown after 3.5 s
    lines = log.getvalue().splitlines()
    assert [line.split(":")[0] for line in lines] == ["descent"] * 4
    assert lines[-1] == "descent: ended at 3.49 / 10.00 s"


def test_a_terminal_gets_a_live_bar():
    master, slave = pty.openpty()
    try:
        with os.fdopen(slave, "w", closefd=False) as tty:
            bar = Progress(2.0, label="flight", stream=tty)
            assert bar.bar is not None
            _drive(bar, [0.001 * k for k in range(2001)])
        out = b""
        while select.select([master], [], [], 0.2)[0]:
            out += os.read(master, 65536)
    finally:
        os.close(master)
        os.close(slave)
    text = out.decode(errors="replace")
    assert "\r" in text                               # redrawn in place
    assert "flight: 100%" in text and "2.00/2.00 s" in text and "realtime" in text


def test_simulate_writes_a_readable_log_through_a_pipe(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "qpdrake.cli", "simulate", "--scenario_name", "two_quad_rod",
         "--scenario_text", "{simulation: {duration: 2.0}}", "--output_dir", str(tmp_path),
         "--no_replay"], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-2000:]
    progress = [line for line in result.stderr.splitlines() if line.startswith("flight:")]
    assert "\r" not in result.stderr
    assert 1 <= len(progress) <= 11 and "100%" in progress[-1], result.stderr[-2000:]
