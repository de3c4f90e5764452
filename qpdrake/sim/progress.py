"""Progress of a long run on stderr, readable on a terminal and in a log file alike.

On a terminal it is tqdm's live bar (rate, elapsed, ETA); when stderr is a file or a pipe
(``| tee run.log``) it writes one plain line at each tenth of the phase instead, so a log
holds at most eleven lines per phase and no carriage returns. Each phase (the flight, the
descent after it) is its own Progress; time past a phase's end is not shown as more than
100 %.
"""

import sys
import time

from tqdm import tqdm

BAR_FORMAT = "{desc}: {percentage:3.0f}%|{bar:30}| {n:.2f}/{total:.2f} s [{elapsed}<{remaining}, {postfix}]"


class Progress:
    """Progress through one phase of simulated (or flight) time.

    duration: the phase's length, s; label: what is shown before it ("flight",
    "descent"); start: simulated time at which the phase begins, s; stream: where to
    write (stderr); steps: lines written when the stream is not a terminal."""

    def __init__(self, duration, label="flight", start=0.0, stream=None, steps=10):
        self.duration, self.label, self.start = float(duration), label, float(start)
        self.stream = stream or sys.stderr
        self.steps = steps
        self.t = 0.0
        self._wall0 = time.perf_counter()
        self._last = -1.0
        self._next_line = 1
        isatty = getattr(self.stream, "isatty", None)
        self.bar = None
        if isatty is not None and isatty():
            self.bar = tqdm(total=self.duration, desc=label, file=self.stream,
                            bar_format=BAR_FORMAT, postfix="0.0x realtime", leave=True)

    def _rate(self):
        return self.t / max(time.perf_counter() - self._wall0, 1e-9)

    def __call__(self, t):
        """Simulated time t (s) has been reached."""
        self.t = min(max(t - self.start, 0.0), self.duration)
        if self.bar is not None:
            now = time.perf_counter()
            if now - self._last >= 0.2 or self.t >= self.duration:
                self._last = now
                self.bar.set_postfix_str(f"{self._rate():.1f}x realtime", refresh=False)
                self.bar.update(self.t - self.bar.n)
            return
        while self._next_line <= self.steps and self.t >= self._next_line * self.duration / self.steps - 1e-9:
            self._line(self._next_line / self.steps)
            self._next_line += 1

    def _line(self, fraction):
        wall = time.perf_counter() - self._wall0
        rate = self._rate()
        left = (self.duration - self.t) / rate if rate > 0 else float("nan")
        self.stream.write(f"{self.label}: {100 * fraction:3.0f}% ({self.t:.2f} / "
                          f"{self.duration:.2f} s, {wall:.1f} s wall, {rate:.1f}x realtime, "
                          f"ETA {left:.0f} s)\n")
        self.stream.flush()

    def close(self):
        """End the phase: the bar stays, or a last line says where the phase stopped."""
        if self.bar is not None:
            self.bar.set_postfix_str(f"{self._rate():.1f}x realtime", refresh=False)
            self.bar.update(self.t - self.bar.n)
            self.bar.close()
        elif self._next_line <= self.steps:
            self.stream.write(f"{self.label}: ended at {self.t:.2f} / {self.duration:.2f} s\n")
            self.stream.flush()
