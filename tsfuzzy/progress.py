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

A search of many small batches (the baselines' tuning: dozens of batches of 6-8 runs) is one
:func:`group`: its batches still show their bar on a terminal, but a non-terminal gets one line for
the whole group, ``    tuning pd (scenario): 163 runs in 18 batches, 3.1 s``, not one per batch::

    with group("tuning pd (scenario)", indent="    "):
        ...   # every batch() opened in here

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

_GROUPS: list["Group"] = []  # the open groups, innermost last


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
        if _GROUPS:
            _GROUPS[-1].add(self.done)
        if self._bar is not None:
            self._bar.close()
        elif self.total and not _GROUPS:
            say(self.summary())

    def __enter__(self) -> "Batch":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def batch(what: str, total: int, *, unit: str = "runs", indent: str = "", bar: bool | None = None) -> Batch:
    """A :class:`Batch` of ``total`` items named ``what`` (``bar``: force the form; None decides)."""
    return Batch(what, total, unit=unit, indent=indent, bar=bar)


class Group:
    """Batches summed into one summary line (see the module docstring); a context manager."""

    def __init__(self, what: str, *, unit: str = "runs", indent: str = ""):
        self.what, self.unit, self.indent = what, unit, indent
        self.done = self.batches = 0
        self.t0 = time.perf_counter()
        self._failed = False

    def add(self, done: int) -> None:
        """A batch of the group ended with ``done`` items finished."""
        self.done += int(done)
        self.batches += 1

    def summary(self) -> str:
        """The line a non-terminal gets when the group ends."""
        seconds = time.perf_counter() - self.t0
        head = f"{self.indent}{self.what}: {self.done} {self.unit} in {self.batches} batch{'es' * (self.batches != 1)}, "
        return head + (f"stopped after {seconds:.1f} s" if self._failed else f"{seconds:.1f} s")

    def __enter__(self) -> "Group":
        _GROUPS.append(self)
        return self

    def __exit__(self, kind, *exc) -> None:
        _GROUPS.remove(self)
        self._failed = kind is not None
        if self.batches and not interactive():
            line = self.summary()
            if _GROUPS:  # nested: the outer group sums it
                _GROUPS[-1].done += self.done
                _GROUPS[-1].batches += self.batches
            else:
                say(line)


def group(what: str, *, unit: str = "runs", indent: str = "") -> Group:
    """A :class:`Group` named ``what``: the batches opened inside it give one summary line together."""
    return Group(what, unit=unit, indent=indent)
