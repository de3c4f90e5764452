"""Progress of a long run, on stderr."""

import sys
import time


class Progress:
    """A one-line progress bar on stderr, redrawn at most every half second."""

    def __init__(self, duration, stream=sys.stderr):
        self.duration, self.stream = duration, stream
        self.last = 0.0
        self.start = time.perf_counter()

    def __call__(self, t):
        now = time.perf_counter()
        if now - self.last < 0.5 and t < self.duration:
            return
        self.last = now
        frac = min(t / self.duration, 1.0)
        bar = "#" * int(30 * frac)
        rate = t / max(now - self.start, 1e-9)
        self.stream.write(f"\r  [{bar:<30}] {t:7.2f} / {self.duration:.2f} s  ({rate:.1f}x realtime)")
        self.stream.flush()

    def close(self):
        self.stream.write("\n")
        self.stream.flush()
