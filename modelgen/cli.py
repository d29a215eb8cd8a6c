"""Shared command-line plumbing: errors become a message on stderr and the exit code of DESIGN.md."""
from __future__ import annotations

import sys
from typing import Callable, Sequence

from .errors import ToolchainError


def run(main: Callable[[Sequence[str]], int], argv: Sequence[str] | None = None) -> int:
    """Call ``main(argv)``; a :class:`ToolchainError` prints ``error: …`` and returns its exit code."""
    try:
        return main(sys.argv[1:] if argv is None else argv)
    except ToolchainError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code


def say(line: str) -> None:
    """Progress output (flushed, so that long stages show where they are)."""
    print(line, flush=True)
