"""Single key presses from a terminal, without blocking and without Enter."""

import os
import select
import sys


class Keyboard:
    """Single keys from a terminal without blocking (no-op when stdin is not a terminal)."""

    def __init__(self, stream=sys.stdin):
        self.stream, self._saved = stream, None
        self._buffer, self._seen = "", {}
        try:
            self.tty = stream.isatty()
        except (AttributeError, ValueError):
            self.tty = False

    def __enter__(self):
        if self.tty:
            import termios
            import tty
            self._saved = termios.tcgetattr(self.stream)
            # TCSANOW, not setcbreak's default TCSAFLUSH: a key pressed while the flight was
            # still starting (gain design, compiling) is read in its first frame, not
            # silently dropped (a pilot's first 'w' was, on a slow start).
            tty.setcbreak(self.stream, termios.TCSANOW)
        return self

    def __exit__(self, *exc):
        if self._saved is not None:
            import termios
            termios.tcsetattr(self.stream, termios.TCSADRAIN, self._saved)

    def keys(self, reader="default"):
        """Keys pressed since ``reader`` last asked (several readers may share one terminal)."""
        if self.tty:
            while select.select([self.stream], [], [], 0)[0]:
                ch = os.read(self.stream.fileno(), 1).decode(errors="replace")
                if not ch:
                    break
                self._buffer += ch
        start = self._seen.get(reader, 0)
        self._seen[reader] = len(self._buffer)
        return self._buffer[start:]
