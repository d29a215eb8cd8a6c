"""The one validator kit of every model-file parser: one wording for every stage.

Each function checks one value and returns it normalised, or raises
:class:`~tsfuzzy.errors.ModelError` whose ``where`` is the caller's field (``<file>: [section].key``)
and whose message reads ``must be <what>, got <value>``; an unknown key names the closest known one.
The parsers (``modelgen.spec``, ``lmi.options``, ``harness.scenario``, ``tsfuzzy.reference``) call
these and add only the rules that are their own.

Examples
--------
>>> number(0.5, "[design].alpha", minimum=0)
0.5
>>> no_unknown({"alpah": 1}, {"alpha", "zeta"}, "[design]")
Traceback (most recent call last):
...
tsfuzzy.errors.ModelError: [design].alpah: unknown key (did you mean alpha?; known: alpha, zeta)
"""
from __future__ import annotations

import difflib
import math
from typing import Any, Iterable, Mapping

from tsfuzzy.errors import ModelError


def got(value: Any) -> str:
    """How a bad value is shown in a message: its TOML-like spelling and, for non-numbers, its type."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, Mapping):
        return "a table " + repr(dict(value))
    if isinstance(value, (list, tuple)):
        return "a list " + repr(list(value))
    return f"{type(value).__name__} {value!r}"


def closest(name: str, known: Iterable[str]) -> str | None:
    """The known name nearest to ``name`` (a typo's likely intent), or ``None`` when none is close."""
    match = difflib.get_close_matches(str(name), sorted(map(str, known)), n=1, cutoff=0.6)
    return match[0] if match else None


def unknown_key(key: Any, known: Iterable[str], where: str, *, extra: str = "") -> ModelError:
    """The error for an unknown ``key`` under ``where`` (``where`` is the table, the key is appended)."""
    known = sorted(map(str, known))
    hint = closest(key, known)
    text = f"unknown key ({'did you mean ' + hint + '?; ' if hint else ''}known: {', '.join(known)}{extra})"
    if not where:
        field = str(key)
    else:  # "<file>:" is a file's top level: "<file>: key"
        field = f"{where} {key}" if where.endswith(":") else f"{where}.{key}"
    return ModelError(text, where=field)


def no_unknown(table: Mapping, known: Iterable[str], where: str, *, extra: str = "") -> None:
    """Refuse the first key of ``table`` (in file order) that is not in ``known``."""
    known = set(known)
    for key in table:
        if key not in known:
            raise unknown_key(key, known, where, extra=extra)


def require(table: Mapping, keys: Iterable[str], where: str) -> None:
    """Refuse a table that lacks one of ``keys``."""
    missing = [k for k in keys if k not in table]
    if missing:
        raise ModelError(f"missing key{'s' if len(missing) > 1 else ''} {', '.join(missing)}", where=where)


def table(value: Any, where: str, what: str = "a table") -> Mapping:
    """A TOML table (mapping)."""
    if not isinstance(value, Mapping):
        raise ModelError(f"must be {what}, got {got(value)}", where=where)
    return value


def number(value: Any, where: str, *, allow_inf: bool = False, minimum: float | None = None,
           maximum: float | None = None, above: float | None = None, below: float | None = None) -> float:
    """A real number (not a boolean), finite unless ``allow_inf``, inside the stated bounds.

    ``minimum``/``maximum`` are inclusive, ``above``/``below`` exclusive.
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ModelError(f"must be a number, got {got(value)}", where=where)
    v = float(value)
    if math.isnan(v) or (math.isinf(v) and not allow_inf):
        raise ModelError(f"must be a finite number{' or inf' if allow_inf else ''}, got {got(value)}",
                         where=where)
    _bounds(v, where, minimum, maximum, above, below)
    return v


def _bounds(v: float, where: str, minimum, maximum, above, below) -> None:
    lo = f"≥ {minimum:g}" if minimum is not None else f"> {above:g}" if above is not None else None
    hi = f"≤ {maximum:g}" if maximum is not None else f"< {below:g}" if below is not None else None
    ok = ((minimum is None or v >= minimum) and (maximum is None or v <= maximum)
          and (above is None or v > above) and (below is None or v < below))
    if not ok:
        what = " and ".join(x for x in (lo, hi) if x)
        raise ModelError(f"must be {what}, got {v:.17g}", where=where)


def integer(value: Any, where: str, lo: int | None = None, hi: int | None = None) -> int:
    """An integer (not a boolean) in ``[lo, hi]`` (either end may be open)."""
    if isinstance(value, bool) or not isinstance(value, int) or (lo is not None and value < lo) \
            or (hi is not None and value > hi):
        span = (f"from {lo} to {hi}" if lo is not None and hi is not None else
                f"≥ {lo}" if lo is not None else f"≤ {hi}" if hi is not None else "")
        raise ModelError(f"must be an integer{' ' + span if span else ''}, got {got(value)}", where=where)
    return value


def boolean(value: Any, where: str) -> bool:
    """``true`` or ``false``."""
    if not isinstance(value, bool):
        raise ModelError(f"must be true or false, got {got(value)}", where=where)
    return value


def choice(value: Any, where: str, choices: Iterable[str]) -> str:
    """One of ``choices`` (a string); a near miss is named."""
    choices = tuple(choices)
    if not isinstance(value, str) or value not in choices:
        hint = closest(value, choices) if isinstance(value, str) else None
        raise ModelError(f"must be one of {', '.join(map(repr, choices))}, got {got(value)}"
                         f"{f' (did you mean {hint!r}?)' if hint else ''}", where=where)
    return value


def per_joint(value: Any, count: int, where: str, what: str = "", *, allow_inf: bool = False,
              minimum: float | None = None, above: float | None = None) -> tuple[float, ...]:
    """A number (the same for every entry) or a list of exactly ``count`` numbers."""
    unit = f" ({what})" if what else ""
    if isinstance(value, (list, tuple)):
        if len(value) != count:
            raise ModelError(f"must be a number or a list of {count} numbers{unit}, got {got(value)}",
                             where=where)
        return tuple(number(v, f"{where}[{i}]", allow_inf=allow_inf, minimum=minimum, above=above)
                     for i, v in enumerate(value))
    return (number(value, where, allow_inf=allow_inf, minimum=minimum, above=above),) * count


def matrix(value: Any, where: str, rows: int | None, cols: Iterable[int]) -> list[list[float]]:
    """A matrix: a non-empty list of equal-length lists of numbers, ``rows`` × one of ``cols``."""
    cols = tuple(cols)
    shape = f"{'' if rows is None else f'{rows} rows and '}{' or '.join(map(str, cols))} columns"
    bad = ModelError(f"must be a matrix (a list of equal-length lists of numbers) with {shape}, "
                     f"got {got(value)}", where=where)
    if not isinstance(value, (list, tuple)) or not value or \
            not all(isinstance(r, (list, tuple)) for r in value):
        raise bad
    out = [[number(v, f"{where}[{i}][{j}]") for j, v in enumerate(r)] for i, r in enumerate(value)]
    if len({len(r) for r in out}) != 1 or len(out[0]) not in cols or (rows is not None and len(out) != rows):
        raise bad
    return out
