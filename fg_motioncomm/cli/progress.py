"""A one-line progress report on stderr: done/total, rate, elapsed time and time left.

``fgmc experiment`` shows it from the start (arm episodes); ``fgmc simulate``, ``replay``,
``run --quiet`` and ``compare`` show it (steps) only once the work has taken more than
:data:`SHOW_AFTER_S`, so that short runs print nothing extra.
"""

from __future__ import annotations

import math
import time
from typing import TextIO

#: A step-by-step command shows its progress once it has run this long (s).
SHOW_AFTER_S = 3.0
#: On a terminal the line is redrawn at most this often (s).
REDRAW_S = 0.25


class Progress:
    """A progress bar on a stream.

    On a terminal the line is redrawn in place; otherwise a line is printed at every tenth of
    the work (after ``show_after_s``), so logs stay short.

    Parameters
    ----------
    stream : text stream
        Usually ``sys.stderr``.
    unit : str
        What is counted (``"arm episodes"``, ``"steps"``).
    show_after_s : float
        Print nothing until the work has run this long (s); 0 shows it at once.
    width : int
        Characters of the bar.
    """

    def __init__(self, stream: TextIO, unit: str = "arm episodes", show_after_s: float = 0.0, width: int = 24) -> None:
        self.stream = stream
        self.unit = unit
        self.show_after_s = float(show_after_s)
        self.width = width
        self.tty = bool(getattr(stream, "isatty", lambda: False)())
        self.t0 = time.perf_counter()
        self.total = self.before = 0
        self._last_decile = -1
        self._last_draw = -math.inf
        self._drawn = False

    def start(self, total: int, done_before: int = 0) -> None:
        """Set the amount of work; ``done_before`` units were already done (a resumed run)."""
        self.total, self.before = total, done_before
        self.t0 = time.perf_counter()
        if done_before:
            print(f"resuming: {done_before}/{total} {self.unit} already in results.jsonl", file=self.stream)
        self.update(0, "")

    def update(self, finished: int, last: str = "") -> None:
        """Redraw after ``finished`` units of this run; ``last`` names the latest."""
        now = time.perf_counter()
        elapsed = now - self.t0
        done = self.before + finished
        if elapsed < self.show_after_s and done < self.total:
            return
        if self.show_after_s and not self._drawn and done >= self.total:
            return  # finished before it was worth showing
        frac = done / self.total if self.total else 1.0
        if self.tty:
            if now - self._last_draw < REDRAW_S and done < self.total:
                return
            self._last_draw = now
            self.stream.write("\r" + self._line(finished, elapsed, last)[:150].ljust(150 if self._drawn else 0))
            self.stream.flush()
            self._drawn = True
            return
        decile = int(frac * 10)
        if decile != self._last_decile or done == self.total:
            self._last_decile = decile
            print(self._line(finished, elapsed, last), file=self.stream, flush=True)
            self._drawn = True

    def _line(self, finished: int, elapsed: float, last: str) -> str:
        done = self.before + finished
        rate = finished / elapsed if finished and elapsed > 0 else 0.0
        left = (self.total - done) / rate if rate > 0 else math.nan
        frac = done / self.total if self.total else 1.0
        fill = int(round(frac * self.width))
        bar = "#" * fill + "-" * (self.width - fill)
        return (
            f"[{bar}] {done}/{self.total} {self.unit}  {_rate(rate)}/s  elapsed {clock(elapsed)}"
            f"  ETA {clock(left)}" + (f"  {last}" if last else "")
        )

    def close(self) -> None:
        """End the line."""
        if self.tty and self._drawn:
            self.stream.write("\n")
            self.stream.flush()
        self._drawn = False


def _rate(rate: float) -> str:
    return f"{rate:.2f}" if rate < 100 else f"{rate:.0f}"


def clock(seconds: float) -> str:
    """``1:02:03``, ``4:05`` or ``--:--`` for an unknown time."""
    if not math.isfinite(seconds):
        return "--:--"
    s = int(round(seconds))
    h, rem = divmod(s, 3600)
    return f"{h}:{rem // 60:02d}:{rem % 60:02d}" if h else f"{rem // 60}:{rem % 60:02d}"


def size_text(n_bytes: float) -> str:
    """``996 MB``, ``12.3 MB``, ``152 kB``: a file size in decimal units."""
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n_bytes >= scale:
            v = n_bytes / scale
            return f"{v:.1f} {unit}" if v < 100 else f"{v:.0f} {unit}"
    return f"{int(n_bytes)} B"


def announce_compilation(stream: TextIO, *parts: str) -> bool:
    """Print the one-off compilation notice when the kernels of ``parts`` are not compiled yet.

    ``parts`` are keys of :data:`fg_motioncomm.running.warmup.KERNEL_MODULES` (``"ekf"``,
    ``"isam2"``, ``"particles"``, ``"planner"``); returns whether the notice was printed.
    """
    from fg_motioncomm.running.warmup import COMPILE_NOTICE, kernels_to_compile

    if not parts or not kernels_to_compile(*parts):
        return False
    print(COMPILE_NOTICE, file=stream, flush=True)
    return True
