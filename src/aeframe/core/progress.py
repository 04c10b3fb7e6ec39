"""Progress of long runs: a tqdm bar on a terminal, periodic log lines otherwise.

A study, a criterion sweep or an MCMC run started from a script, a pipe or CI has no terminal to
draw a bar on, yet its user still needs to see that it moves and when it will finish; there a
line like ``study flexibility-sweep: 340/1080 jobs (31 %), 25 s, about 54 s left`` goes to
stderr every :data:`LOG_INTERVAL` seconds (and at the end).
"""

from __future__ import annotations

import sys
import time
from typing import Any, TextIO

#: seconds between two log lines when the output is not a terminal
LOG_INTERVAL = 10.0


def _is_tty(stream: TextIO) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


class Progress:
    """Count done units of a long task and show it (a context manager).

    Parameters
    ----------
    total
        Units expected (``None``: unknown).
    desc
        What runs (first word of every line).
    unit
        Name of one unit (``"job"``, ``"step"``).
    enabled
        ``False``: show nothing; ``None``/``True``: a bar on a terminal, log lines otherwise.
    initial
        Units already done (a resumed run).
    stream
        Where to write (default ``sys.stderr``).
    interval
        Seconds between log lines (default :data:`LOG_INTERVAL`).
    """

    def __init__(self, total: int | None, desc: str, unit: str = "it", *,
                 enabled: bool | None = True, initial: int = 0, stream: TextIO | None = None,
                 interval: float | None = None, leave: bool = True) -> None:
        self.total, self.desc, self.unit = total, desc, unit
        self.n = self.start_n = int(initial)
        self.stream = stream if stream is not None else sys.stderr
        self.interval = LOG_INTERVAL if interval is None else float(interval)
        self.postfix: dict[str, Any] = {}
        self.enabled = enabled is not False
        self._bar: Any = None
        self._t0 = self._last = time.monotonic()
        self._closed = False
        if self.enabled and _is_tty(self.stream):
            from tqdm.auto import tqdm
            self._bar = tqdm(total=total, initial=initial, desc=desc, unit=unit, leave=leave,
                             dynamic_ncols=True, file=self.stream)

    @property
    def mode(self) -> str:
        """``"bar"``, ``"log"`` or ``"off"``."""
        return "off" if not self.enabled else ("bar" if self._bar is not None else "log")

    def update(self, n: int = 1) -> None:
        """``n`` more units done."""
        self.n += n
        if self._bar is not None:
            self._bar.update(n)
        elif self.enabled and time.monotonic() - self._last >= self.interval:
            self._log()

    def set_postfix(self, **values: Any) -> None:
        """Extra state shown after the count (``failed=2``, ``tau=31.2``)."""
        self.postfix.update(values)
        if self._bar is not None:
            self._bar.set_postfix(**values)

    def line(self) -> str:
        """The current state as one log line."""
        elapsed = time.monotonic() - self._t0
        done = self.n - self.start_n
        text = f"{self.desc}: {self.n}"
        if self.total:
            text += f"/{self.total} {self.unit}s ({100.0 * self.n / self.total:.0f} %)"
        else:
            text += f" {self.unit}s"
        text += f", {elapsed:.0f} s"
        if self.total and done > 0 and self.n < self.total:
            text += f", about {elapsed / done * (self.total - self.n):.0f} s left"
        if self.postfix:
            text += ", " + ", ".join(f"{k}={v}" for k, v in self.postfix.items())
        return text

    def _log(self) -> None:
        self._last = time.monotonic()
        print(self.line(), file=self.stream, flush=True)

    def close(self) -> None:
        """Finish: close the bar, or write the last log line."""
        if self._closed:
            return
        self._closed = True
        if self._bar is not None:
            self._bar.close()
        elif self.enabled and self.n > self.start_n:
            self._log()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


__all__ = ["LOG_INTERVAL", "Progress"]
