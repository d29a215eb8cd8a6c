"""Shared command-line plumbing: errors become a message on stderr and the exit code of docs/design.md."""
from __future__ import annotations

import argparse
import copy
import json
import sys
import tomllib
from typing import Any, Callable, Mapping, Sequence

from .errors import ModelError, ToolchainError


def run(main: Callable[[Sequence[str]], int], argv: Sequence[str] | None = None) -> int:
    """Call ``main(argv)``; a :class:`ToolchainError` prints ``error: …`` and returns its exit code."""
    try:
        return main(sys.argv[1:] if argv is None else argv)
    except ToolchainError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code
    except BrokenPipeError:  # output piped into `head` and the like: not an error of ours
        sys.stdout = None
        return 0


def say(line: str) -> None:
    """Progress output (flushed, so that long stages show where they are)."""
    print(line, flush=True)


def merge(dst: dict, src: Mapping) -> dict:
    """Merge nested table ``src`` into ``dst`` in place (sub-tables merge, other values replace)."""
    for key, value in src.items():
        if isinstance(value, Mapping) and isinstance(dst.get(key), Mapping):
            merge(dst[key], value)
        else:
            dst[key] = dict(value) if isinstance(value, Mapping) else value
    return dst


def merged(*tables: Mapping) -> dict:
    """A new dict: ``tables`` merged left to right with :func:`merge`; none is modified.

    Parameters
    ----------
    *tables : Mapping
        Nested tables; a later one's values replace an earlier one's, sub-tables merge.

    Returns
    -------
    dict
        The merged table, a deep copy: changing it changes none of ``tables``.
    """
    out: dict = {}
    for t in tables:
        merge(out, copy.deepcopy(dict(t)))
    return out


def parse_overrides(items: Sequence[str], section: str) -> dict:
    """``--set KEY=VALUE`` strings → a nested dict of overrides for the model file's ``section``.

    VALUE is TOML (``2``, ``[0.1, 0, 0, 0]``, ``{kp = 1000, kd = 30}``); a bare word such as
    ``as_printed`` is taken as a string. Dotted keys (``mismatch.m2=1.5``) reach into sub-tables.
    """
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ModelError(f"expected KEY=VALUE, got {item!r}", where="command line: --set")
        try:
            table = tomllib.loads(f"{key} = {value}")
        except tomllib.TOMLDecodeError:
            try:
                table = tomllib.loads(f"{key} = {json.dumps(value.strip())}")
            except tomllib.TOMLDecodeError as exc:
                raise ModelError(f"not a TOML key and value: {item!r} ({exc})",
                                 where=f"command line: {section}.{key}") from None
        merge(out, table)
    return out


class Parser(argparse.ArgumentParser):
    """``argparse`` whose errors are :class:`ModelError` (exit 2, like a bad model file), printed by :func:`run`."""

    def error(self, message):
        raise ModelError(message, where="command line")
