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
