"""The measurement chain's formulas that more than one stage evaluates (lmi certifies the loop, codegen
writes its constants, harness runs it): one definition, so every stage sees the same double."""
from __future__ import annotations

import math


def filter_pole(velocity_filter_hz: float, dt: float) -> float:
    """The discrete pole ``a = exp(−2π f dt)`` of the first-order velocity filter (``f`` in Hz, ``dt``
    in s); 0 for ``f = 0`` (no filter). The filtered estimate is ``v̂_k = a v̂_{k−1} + (1 − a) v_k``."""
    f = float(velocity_filter_hz or 0.0)
    return math.exp(-2.0 * math.pi * f * float(dt)) if f else 0.0


def filter_hz(pole: float, dt: float) -> float:
    """The inverse of :func:`filter_pole`: the cut-off in Hz of the pole ``a`` at ``dt`` (0 for a = 0)."""
    return -math.log(pole) / (2.0 * math.pi * dt) if pole else 0.0


def filter_range(cutoffs) -> tuple[float, float] | None:
    """``(lo, hi)`` when ``cutoffs`` (``[uncertainty.sensing].velocity_filter_hz``) is a range that can be
    cut into pieces, two numbers with ``0 < lo < hi`` in either order; None for anything else."""
    if not isinstance(cutoffs, (list, tuple)) or len(cutoffs) != 2 or not all(
            isinstance(f, (int, float)) and not isinstance(f, bool) for f in cutoffs):
        return None
    lo, hi = sorted(float(f) for f in cutoffs)
    return (lo, hi) if 0 < lo < hi else None


VELOCITY = ("exact", "difference")  # what the controller gets as the joint speed


class SensingValueError(ValueError):
    """A measurement-chain value out of its range; the caller names the file and key."""


def velocity_kind(value) -> str:
    """``velocity``: ``"exact"`` (the true speed) or ``"difference"`` (backward difference of the
    measured angles)."""
    if value not in VELOCITY:
        raise SensingValueError(f"expected one of {', '.join(map(repr, VELOCITY))}, got {value!r}")
    return value


def filter_cutoff(value: float, dt: float) -> float:
    """``velocity_filter_hz``: a number in [0, Nyquist of dt) (0 = no filter)."""
    nyquist = 0.5 / dt
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 <= value < nyquist:
        raise SensingValueError(f"must be in [0, {nyquist:g}) Hz (below the Nyquist frequency of dt; 0 = no "
                                f"filter), got {value!r}")
    return float(value)


def delay_periods(value) -> int:
    """``delay_steps``: 0 or 1 periods of computation delay."""
    if isinstance(value, bool) or value not in (0, 1):
        raise SensingValueError(f"0 or 1 periods of computation delay are supported, got {value!r}")
    return int(value)
