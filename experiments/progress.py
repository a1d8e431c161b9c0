"""Progress of a running sweep: a bar per arm on a terminal, a line a minute in a log file.

On a terminal (stderr a TTY) each arm gets a ``tqdm`` bar that reads ``compiling`` until the
first chunk of evaluations is done, then the arm's rate and ETA and, after it, the ETA of the
whole sweep (:class:`SweepClock`). When stderr is not a terminal (``> log 2>&1``, a batch
job) there is no bar; instead :class:`ArmProgress` writes one line when an arm starts and at
most one a minute after that (arm, evaluations done/total, elapsed, ETA), and the sweep logs
every checkpoint save with the same numbers (:meth:`ArmProgress.describe`).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import Any, TextIO

#: Seconds between two progress lines when stderr is not a terminal.
LINE_EVERY_S = 60.0


def duration(s: float) -> str:
    """``45 s``, ``12 min``, ``2.4 h`` (rounded for a progress line)."""
    if s < 90:
        return f"{s:.0f} s"
    return f"{s / 60:.0f} min" if s < 5400 else f"{s / 3600:.1f} h"


class SweepClock:
    """The sweep's ETA from the work done so far: each arm's work is its env steps summed over
    its runs, and the pace is that of the arms run so far in this sweep (arms already done
    count as no work). Deep arms cost far more per env step than tabular ones, so the ETA is
    rough while the sweep's mix changes."""

    def __init__(self, work: list[float], clock: Callable[[], float] = time.monotonic):
        self.work = [float(w) for w in work]
        self.left = float(sum(work))  # work not yet done, arms not yet started included
        self.done = 0.0  # work done by the arms run in this sweep
        self.t0 = clock()
        self.clock = clock

    def at_arm(self, i: int) -> None:
        """Arm ``i`` starts: the work left is that of arms ``i, i + 1, ...``."""
        self.left = float(sum(self.work[i:]))

    def advance(self, work: float) -> None:
        """``work`` more of the running arm is done."""
        self.done += work
        self.left -= work

    def eta_s(self) -> float | None:
        """Seconds the sweep still needs at its pace so far (``None`` before any work)."""
        if self.done <= 0:
            return None
        return (self.clock() - self.t0) / self.done * max(self.left, 0.0)


class ArmProgress:
    """The progress display of one running arm (see the module docstring).

    ``update(done, total)`` after each chunk (``resumed=True`` for the evaluations restored
    from a checkpoint); ``close()`` at the end. ``tty`` defaults to ``stream.isatty()``;
    ``enabled=False`` (``--no-progress``) shows nothing.
    """

    def __init__(
        self,
        name: str,
        desc: str,
        total: int,
        *,
        work_per_eval: float = 0.0,
        sweep: SweepClock | None = None,
        enabled: bool = True,
        stream: TextIO | None = None,
        tty: bool | None = None,
        clock: Callable[[], float] = time.monotonic,
        every_s: float = LINE_EVERY_S,
    ):
        self.name, self.total, self.done = name, int(total), 0
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(tty if tty is not None else getattr(self.stream, "isatty", bool)())
        self.enabled, self.clock, self.every_s = enabled, clock, every_s
        self.sweep, self.work_per_eval = sweep, float(work_per_eval)
        self.t0 = clock()
        self.first: tuple[float, int] | None = None  # (time, done) after the first new chunk
        self.resumed = 0
        self.last_line = self.t0
        self.bar: Any = None
        if not enabled:
            return
        if self.tty:
            from tqdm import tqdm

            self.bar = tqdm(
                total=self.total,
                desc=desc,
                unit="eval",
                leave=False,
                file=self.stream,
                bar_format="{desc}: compiling ({elapsed})",
            )
        else:
            self._line(f"0/{self.total} evaluations, compiling")

    def _line(self, text: str) -> None:
        print(f"[progress] {self.name}: {text}", file=self.stream, flush=True)
        self.last_line = self.clock()

    def eta_s(self) -> float | None:
        """Seconds the arm still needs at its pace after its first (compiling) chunk, or at its
        pace overall while only one chunk is done; ``None`` before any."""
        now, left = self.clock(), self.total - self.done
        if self.first is not None and self.done > self.first[1]:
            t, d = self.first
            return (now - t) / (self.done - d) * left
        new = self.done - self.resumed
        return (now - self.t0) / new * left if new > 0 else None

    def _sweep_eta_s(self, arm_eta: float | None) -> float | None:
        """The sweep's ETA, never less than the running arm's: the sweep's pace mixes cheap
        gridworld steps with costly deep ones, and after a run of gridworld arms it would
        promise the sweep's end before this arm's."""
        sweep = self.sweep.eta_s() if self.sweep is not None else None
        if sweep is None or arm_eta is None:
            return sweep
        return max(sweep, arm_eta)

    def describe(self) -> str:
        """``3/10 evaluations, 2 min elapsed, about 5 min left[, sweep about 1.2 h left]``."""
        text = f"{self.done}/{self.total} evaluations, {duration(self.clock() - self.t0)} elapsed"
        eta = self.eta_s()
        if eta is not None:
            text += f", about {duration(eta)} left"
        sweep = self._sweep_eta_s(eta)
        if sweep is not None:
            text += f", sweep about {duration(sweep)} left"
        return text

    def update(self, done: int, total: int, resumed: bool = False) -> None:
        """The arm has ``done`` of ``total`` evaluations."""
        done, self.total = int(done), int(total)
        if resumed:
            self.done = self.resumed = done
        else:
            if self.sweep is not None:
                self.sweep.advance((done - self.done) * self.work_per_eval)
            self.done = done
            if self.first is None:
                self.first = (self.clock(), done)
        if not self.enabled:
            return
        if self.bar is not None:
            self._update_bar(resumed)
        elif self.clock() - self.last_line >= self.every_s:
            self._line(self.describe())

    def _update_bar(self, resumed: bool) -> None:
        bar = self.bar
        bar.total = self.total
        if resumed:  # start the bar (and its rate) at the evaluations already done
            bar.n = bar.last_print_n = bar.initial = self.done
            bar.refresh()
            return
        bar.bar_format = None  # the default: percentage, bar, rate, arm ETA
        sweep = self._sweep_eta_s(self.eta_s())
        if sweep is not None:
            bar.set_postfix_str(f"sweep ETA {duration(sweep)}", refresh=False)
        bar.update(max(0, self.done - bar.n))

    def saved(self) -> None:
        """A checkpoint was written: the next minute's line is due a minute from now."""
        self.last_line = self.clock()

    def close(self) -> None:
        """Remove the bar (the arm's summary line follows in the log)."""
        if self.bar is not None:
            self.bar.close()
            self.bar = None
