"""A progress bar on stderr for the long survey commands (``survey map``, ``qc``, ``report``).

Drawn only on a terminal: a pipe, a file or a test's captured stderr get nothing, so
``--json`` on stdout and logs stay clean. Stages are weighted into one bar
(``stage(name, start, end)`` maps the stage's own 0..1 onto that span of the bar);
redrawn at most ten times a second; cleared when done. Standard library only.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

WIDTH = 30


def bar(fraction: float, width: int = WIDTH) -> str:
    """``[#####-----]`` for ``fraction`` in 0..1 (clamped)."""
    f = min(1.0, max(0.0, fraction))
    filled = round(f * width)
    return "[" + "#" * filled + "-" * (width - filled) + "]"


class Progress:
    def __init__(self, label: str, stream: TextIO | None = None, *, enabled: bool | None = None) -> None:
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        if enabled is None:
            isatty = getattr(self.stream, "isatty", None)
            enabled = bool(isatty()) if callable(isatty) else False
        self.enabled = enabled
        self._span = (0.0, 1.0)
        self._name = ""
        self._last = 0.0
        self._width = 0

    def stage(self, name: str, start: float, end: float) -> None:
        """Begin a stage that fills the bar from ``start`` to ``end`` (fractions)."""
        self._span = (start, end)
        self._name = name
        self._draw(start, force=True)

    def __call__(self, done: int, total: int) -> None:
        """The current stage's progress, ``done`` of ``total`` (a gridding callback)."""
        a, b = self._span
        self._draw(a + (b - a) * (done / total if total else 1.0), force=done >= total)

    def _draw(self, fraction: float, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if not force and now - self._last < 0.1:
            return
        self._last = now
        text = f"{self.label}: {bar(fraction)} {fraction * 100:3.0f} %  {self._name}"
        pad = max(0, self._width - len(text))
        self._width = len(text)
        self.stream.write("\r" + text + " " * pad)
        self.stream.flush()

    def close(self) -> None:
        """Clear the bar's line."""
        if self.enabled and self._width:
            self.stream.write("\r" + " " * self._width + "\r")
            self.stream.flush()
            self._width = 0

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
