"""Progress of the long stages' batches: one updating line on a terminal, one summary line otherwise.

A batch is a known number of items (harness runs) done one after another or by a pool::

    from tsfuzzy.progress import batch

    with batch("tuning pd (grid)", len(cases), indent="    ") as progress:
        results = run_batch(fn, ctx, cases, progress=progress)   # progress(done) after each item

* On a terminal (stdout and stderr both TTYs), a `tqdm <https://tqdm.github.io>`_ bar on stderr,
  updated in place and erased when the batch ends: the stage's own summary lines stay, the bar of
  the next batch takes the same line.
* Otherwise (CI, a log, ``| tee``, the tests' captured output), nothing while the batch runs and
  one line when it ends: ``    tuning pd (grid): 54/54 runs, 12.3 s``; a batch that raised
  ends with ``    tuning pd (grid): 17/54 runs, stopped after 4.1 s``.

``TSFUZZY_PROGRESS=bar`` or ``=lines`` forces either form (``auto``, the default, decides as above).
This is the one place that decides; the stages call :func:`batch` (or :func:`interactive`).
"""
from __future__ import annotations

import os
import sys
import time
from typing import Any

from .cli import say

ENV = "TSFUZZY_PROGRESS"  #: ``auto`` (default), ``bar`` or ``lines``


def _isatty(stream: Any) -> bool:
    try:
        return bool(stream is not None and stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False


def interactive() -> bool:
    """True when progress is shown as an updating bar (see the module docstring), else summary lines."""
    mode = os.environ.get(ENV, "auto").strip().lower()
    if mode == "bar":
        return True
    if mode == "lines":
        return False
    return _isatty(sys.stdout) and _isatty(sys.stderr) and os.environ.get("TERM") != "dumb"


class Batch:
    """Progress of one batch of ``total`` items; call it with the number done (``run_batch``'s
    ``progress``), close it (or use it as a context manager) when the batch ends."""

    def __init__(self, what: str, total: int, *, unit: str = "runs", indent: str = "", bar: bool | None = None):
        self.what, self.total, self.unit, self.indent = what, int(total), unit, indent
        self.done = 0
        self.t0 = time.perf_counter()
        self._bar = None
        self._closed = False
        if interactive() if bar is None else bar:
            from tqdm import tqdm

            self._bar = tqdm(total=self.total, desc=f"{indent}{what}", unit=unit.rstrip("s") or unit,
                             leave=False, file=sys.stderr, dynamic_ncols=True, mininterval=0.2,
                             bar_format="{desc}: {n_fmt}/{total_fmt} " + unit
                                        + " |{bar}| {elapsed}<{remaining}")

    def __call__(self, done: int) -> None:
        """``done`` items of the batch are finished (a count, not an increment)."""
        done = int(done)
        if self._bar is not None and done > self.done:
            self._bar.update(done - self.done)
        self.done = max(self.done, done)

    @property
    def seconds(self) -> float:
        """Seconds since the batch started."""
        return time.perf_counter() - self.t0

    def summary(self) -> str:
        """The line a non-terminal gets when the batch ends."""
        head = f"{self.indent}{self.what}: {self.done}/{self.total} {self.unit}, "
        return head + (f"{self.seconds:.1f} s" if self.done >= self.total else f"stopped after {self.seconds:.1f} s")

    def close(self) -> None:
        """End the batch: erase the bar, or print :meth:`summary` (not for an empty batch). A second
        call does nothing."""
        if self._closed:
            return
        self._closed = True
        if self._bar is not None:
            self._bar.close()
        elif self.total:
            say(self.summary())

    def __enter__(self) -> "Batch":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def batch(what: str, total: int, *, unit: str = "runs", indent: str = "", bar: bool | None = None) -> Batch:
    """A :class:`Batch` of ``total`` items named ``what`` (``bar``: force the form; None decides)."""
    return Batch(what, total, unit=unit, indent=indent, bar=bar)
