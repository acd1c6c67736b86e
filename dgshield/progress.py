"""Progress output of the commands that fits where it goes.

``progress_bar(total, ...)`` is a tqdm bar when the stream (standard error by default) is a
terminal. Anywhere else (a log file, a pipe, a CI job) a redrawn bar would write every update as
a new chunk of text, so there it is a ``LineProgress``: one plain line each time another tenth of
the total is done (at most eleven lines per bar, with the start and the end), or nothing at all
with ``enabled=False`` (the commands' ``--no-progress``).

Both kinds answer ``update(n)``, ``set_description(text)``, ``set_postfix_str(text)``,
``write(text, file=None)``, ``close()`` and ``n`` (the count so far), the part of tqdm's interface
the commands use.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

__all__ = ["progress_bar", "LineProgress", "NoProgress"]


class NoProgress:
    """What ``progress_bar(..., enabled=False)`` returns: counts, writes nothing."""

    def __init__(self, total: int = 0, initial: int = 0):
        self.total, self.n = int(total), int(initial)

    def update(self, n: int = 1) -> None:
        self.n += int(n)

    def set_description(self, text: str) -> None:
        pass

    def set_postfix_str(self, text: str, refresh: bool = True) -> None:
        pass

    def write(self, text: str, file: TextIO | None = None) -> None:
        print(text, file=sys.stdout if file is None else file, flush=True)

    def close(self) -> None:
        pass


class LineProgress(NoProgress):
    """Progress as plain lines: one whenever the count passes another ``step`` of ``total``
    (a fraction, default a tenth), and one at ``close`` if the last line was not at the end.

    A line reads ``DESC: 40 % (400/1000 step, 12 s) POSTFIX``."""

    def __init__(self, total: int, *, initial: int = 0, desc: str = "", unit: str = "step",
                 stream: TextIO | None = None, step: float = 0.1):
        if not 0.0 < float(step) <= 1.0:
            raise ValueError(f"step: expected a fraction in (0, 1], got {step}")
        super().__init__(total, initial)
        self.desc, self.unit, self.step = desc, unit, float(step)
        self.stream = stream
        self.postfix = ""
        self._start = time.perf_counter()
        self._reported = self._tenth(self.n)  # the last fraction index written
        self._closed = False

    def _tenth(self, count: int) -> int:
        if self.total <= 0:
            return 0
        return int(min(count, self.total) / self.total / self.step + 1e-9)

    def _line(self) -> None:
        out = sys.stderr if self.stream is None else self.stream
        pct = 100.0 * min(self.n, self.total) / self.total if self.total > 0 else 100.0
        head = f"{self.desc}: " if self.desc else ""
        tail = f" {self.postfix}" if self.postfix else ""
        out.write(f"{head}{pct:3.0f} % ({self.n}/{self.total} {self.unit}, "
                  f"{time.perf_counter() - self._start:.0f} s){tail}\n")
        out.flush()

    def update(self, n: int = 1) -> None:
        super().update(n)
        index = self._tenth(self.n)
        if index > self._reported:
            self._reported = index
            self._line()

    def set_description(self, text: str) -> None:
        self.desc = str(text)

    def set_postfix_str(self, text: str, refresh: bool = True) -> None:
        self.postfix = str(text)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self.total > 0 and self._reported < self._tenth(self.total) and self.n > 0:
            self._line()  # an early end (a converged solve): say where it stopped


def _is_terminal(stream) -> bool:
    isatty = getattr(stream, "isatty", None)
    try:
        return bool(isatty()) if isatty is not None else False
    except (OSError, ValueError):  # a closed or detached stream
        return False


def progress_bar(total: int, *, enabled: bool = True, initial: int = 0, desc: str = "",
                 unit: str = "step", stream: TextIO | None = None, **tqdm_options):
    """A progress bar for ``total`` units: tqdm on a terminal, ``LineProgress`` elsewhere,
    ``NoProgress`` when not ``enabled``. ``stream`` defaults to ``sys.stderr`` (read at the
    call); ``tqdm_options`` (e.g. ``leave``, ``mininterval``) go to tqdm only."""
    if not enabled:
        return NoProgress(total, initial)
    out = sys.stderr if stream is None else stream
    if not _is_terminal(out):
        return LineProgress(total, initial=initial, desc=desc, unit=unit, stream=out)
    from tqdm import tqdm

    options = {"dynamic_ncols": True, **tqdm_options}
    return tqdm(total=total, initial=initial, desc=desc or None, unit=unit, file=out, **options)
