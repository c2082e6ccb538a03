"""A small progress bar on stderr, shown only on a terminal (no dependency).

Use it for long work: frames within a film, films within a batch::

    with ProgressBar(total=len(frames), label="film_07", enabled=progress) as bar:
        for frame in frames:
            ...
            bar.update()

The bar draws nothing when ``enabled`` is false (``--quiet``) or when the
stream is not a TTY (a log file, a pipe, pytest's capture), so logs stay clean.
It redraws at most every ``min_interval_s`` seconds, and clears its line on exit
so that messages printed afterwards start on a fresh line.
"""

from __future__ import annotations

import sys
import time
from typing import Iterable, Iterator, TextIO, TypeVar

T = TypeVar("T")


def _is_tty(stream: TextIO) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):   # closed or a stream without isatty
        return False


def _clock(seconds: float) -> str:
    seconds = int(round(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:d}:{s:02d}"


class ProgressBar:
    """``label [#####.....] done/total elapsed<eta`` redrawn in place on ``stream``.

    Parameters
    ----------
    total : number of steps (0 or less draws a counter without a bar).
    label : short text before the bar (a film name, "batch").
    enabled : False for --quiet; the bar also stays silent when ``stream`` is not a TTY.
    stream : where to draw (default ``sys.stderr``, looked up when the bar is made).
    width : characters of the bar itself.
    min_interval_s : minimum time between redraws, seconds.
    """

    def __init__(self, total: int, label: str = "", *, enabled: bool = True,
                 stream: TextIO | None = None, width: int = 28, min_interval_s: float = 0.1):
        self.total = int(total)
        self.label = label
        self.stream = sys.stderr if stream is None else stream
        self.active = bool(enabled) and _is_tty(self.stream)
        self.width = width
        self.min_interval_s = min_interval_s
        self.done = 0
        self._t0 = time.monotonic()
        self._last_draw = -float("inf")
        self._drawn = False

    def line(self) -> str:
        """The text of the bar as it would be drawn now (without the carriage return)."""
        elapsed = time.monotonic() - self._t0
        if self.total > 0:
            frac = min(max(self.done / self.total, 0.0), 1.0)
            fill = int(round(frac * self.width))
            bar = "#" * fill + "." * (self.width - fill)
            eta = (elapsed / self.done * (self.total - self.done)) if self.done else float("nan")
            eta_text = _clock(eta) if eta == eta else "?"
            text = f"[{bar}] {self.done}/{self.total} {_clock(elapsed)}<{eta_text}"
        else:
            text = f"{self.done} {_clock(elapsed)}"
        return f"{self.label} {text}" if self.label else text

    def update(self, n: int = 1, label: str | None = None) -> None:
        """Advance by ``n`` steps (and optionally change the label)."""
        self.done += n
        if label is not None:
            self.label = label
        if not self.active:
            return
        now = time.monotonic()
        if now - self._last_draw >= self.min_interval_s or self.done >= self.total:
            self._last_draw = now
            self.stream.write("\r" + self.line() + "\x1b[K")
            self.stream.flush()
            self._drawn = True

    def close(self) -> None:
        """Erase the bar's line (only if something was drawn)."""
        if self.active and self._drawn:
            self.stream.write("\r\x1b[K")
            self.stream.flush()
            self._drawn = False

    def __enter__(self) -> "ProgressBar":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def progress_iter(items: Iterable[T], total: int | None = None, label: str = "", *,
                  enabled: bool = True, stream: TextIO | None = None) -> Iterator[T]:
    """Iterate over ``items`` with a :class:`ProgressBar` (``total`` defaults to ``len(items)``)."""
    if total is None:
        total = len(items)  # type: ignore[arg-type]
    with ProgressBar(total, label, enabled=enabled, stream=stream) as bar:
        for item in items:
            yield item
            bar.update()
