"""A minimal progress bar on stderr (no dependency), off when stderr is not a terminal."""

from __future__ import annotations

import sys
import time

__all__ = ["Progress"]


class Progress:
    """Progress over ``total`` steps: ``update(i, note)``; ``close()`` ends the line.

    ``enabled=None`` shows the bar only when stderr is a terminal.
    """

    def __init__(self, total: int, desc: str = "", enabled: bool | None = None, stream=None):
        self.stream = stream or sys.stderr
        self.total = max(int(total), 1)
        self.desc = desc
        self.enabled = (hasattr(self.stream, "isatty") and self.stream.isatty()) if enabled is None else enabled
        self.start = time.perf_counter()
        self._last = 0.0

    def update(self, i: int, note: str = "") -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self._last < 0.1 and i < self.total:
            return
        self._last = now
        frac = min(i / self.total, 1.0)
        bar = "#" * int(30 * frac) + "-" * (30 - int(30 * frac))
        self.stream.write(f"\r{self.desc} [{bar}] {i}/{self.total} {now - self.start:6.1f}s {note}\033[K")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
