"""Progress lines with an ETA for the examples' long loops (no dependency; tqdm is not needed).

    progress = Progress(4000, "Adam step")
    for i in range(4000):
        ...
        progress.update(i + 1, f"loss {value:.4g}")

prints, flushed, a line such as

    Adam step 400/4000 (10 %), loss 0.0412, elapsed 31 s, ETA 4 min 40 s

whenever another tenth of the work is done or 15 s have passed since the last line, and at the
end. ``work`` (a fraction) replaces ``done / total`` where steps cost unequal amounts.

The ETA extrapolates the time per unit of work measured between updates, leaving out the
updates that took over 10 times the lower quartile (the compilation of the first steps, which
does not recur); it reads "ETA ?" until 5 updates have been timed. The loop's arithmetic is
untouched: ``update`` only reads a clock and prints.

The scripts import this module from their own folder (they put ``examples/`` on ``sys.path``),
so it is found when they run as scripts and when the tests load them from a file path.
"""

from __future__ import annotations

import sys
import time


def duration(seconds):
    """``31 s``, ``4 min 40 s``, ``1 h 05 min``."""
    s = max(0, int(round(seconds)))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"


class Progress:
    """Periodic progress lines for a loop of ``total`` steps (see the module's docstring).

    every: the fraction of the work between two lines (0.1: every 10 %); seconds: the longest
    wait between two lines; prefix: put before every line; stream: sys.stdout by default (read
    when a line is printed, so that redirections and pytest's capture see it)."""

    MIN_TIMED = 5  # updates timed before an ETA is given
    OUTLIER = 10.0  # updates slower than this times the lower quartile are left out

    def __init__(self, total, label="step", every=0.1, seconds=15.0, prefix="  ", stream=None):
        self.total, self.label, self.every, self.seconds = int(total), label, every, seconds
        self.prefix, self.stream = prefix, stream
        self.start = self.last = self.previous = time.perf_counter()
        self.last_fraction = self.previous_fraction = 0.0
        self.timed = []  # (seconds, fraction of the work) between consecutive updates

    def fraction(self, done, work=None):
        return done / self.total if work is None else work

    def eta(self, fraction):
        """Seconds to go (nan: not known yet)."""
        if fraction >= 1.0:
            return 0.0
        if len(self.timed) < self.MIN_TIMED:
            return float("nan")
        rates = sorted(dt / dw for dt, dw in self.timed)
        limit = self.OUTLIER * rates[len(rates) // 4]  # the lower quartile's time per work
        kept = [(dt, dw) for dt, dw in self.timed if dt / dw <= limit]
        return sum(dt for dt, _ in kept) / sum(dw for _, dw in kept) * (1.0 - fraction)

    def line(self, done, message="", work=None, now=None):
        """The progress line after ``done`` steps (``work``: the fraction of the work done)."""
        now = time.perf_counter() if now is None else now
        fraction = self.fraction(done, work)
        eta = self.eta(fraction)
        share = "" if work is None else " of the work"
        parts = [f"{self.label} {done}/{self.total} ({100 * fraction:.0f} %{share})"]
        if message:
            parts.append(message)
        parts.append(f"elapsed {duration(now - self.start)}")
        parts.append("ETA ?" if eta != eta else f"ETA {duration(eta)}")  # nan: not known yet
        return self.prefix + ", ".join(parts)

    def due(self, done, work=None, now=None):
        """Whether a line is due after ``done`` steps: another ``every`` of the work, or
        ``seconds`` since the last line, or the end."""
        now = time.perf_counter() if now is None else now
        fraction = self.fraction(done, work)
        crossed = int(fraction / self.every + 1e-9) > int(self.last_fraction / self.every + 1e-9)
        return crossed or now - self.last >= self.seconds or done >= self.total

    def update(self, done, message="", work=None):
        """After ``done`` steps: print the line if it is due; returns it (or None)."""
        now = time.perf_counter()
        fraction = self.fraction(done, work)
        if fraction > self.previous_fraction:
            self.timed.append((now - self.previous, fraction - self.previous_fraction))
        self.previous, self.previous_fraction = now, fraction
        if not self.due(done, work, now):
            return None
        text = self.line(done, message, work, now)
        print(text, file=self.stream or sys.stdout, flush=True)
        self.last, self.last_fraction = now, fraction
        return text
