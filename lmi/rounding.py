"""Decimal rounding of the certified numbers: gains, Lyapunov matrices and bounds.

The one place where :mod:`lmi.synthesis`, :mod:`lmi.loop_certificate` and :mod:`lmi.loop_synthesis`
round what they write (a module below all three, so that they need not import each other for it).
"""
from __future__ import annotations

import decimal
import math

import numpy as np


def round_matrix(a, digits: int) -> np.ndarray:
    """Entry (i, j) rounded to the decimal place of the ``digits``-th significant digit of
    √(max|row i|·max|column j|) (correctly rounded, so the same double on every machine). The scale is
    the entry's row and column, not the entry itself: a small entry beside large ones carries their
    round-off, and a whole row or column of small numbers (P1's angle block) keeps its own precision.

    Parameters
    ----------
    a : array_like
        The matrix; anything that is not a non-empty 2-D array is returned as a float copy.
    digits : int
        Significant digits kept, relative to each entry's row and column scale.

    Returns
    -------
    numpy.ndarray
        The rounded matrix (zeros where the row and column scale is zero).
    """
    a = np.asarray(a, float)
    if a.ndim != 2 or not a.size:
        return a.copy()
    rmax, cmax = np.max(np.abs(a), axis=1), np.max(np.abs(a), axis=0)
    out = np.zeros_like(a)
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            scale = math.sqrt(float(rmax[i]) * float(cmax[j]))
            if scale > 0:
                places = digits - 1 - math.floor(math.log10(scale))
                out[i, j] = round(float(a[i, j]), places) + 0.0
    return out


def ceil_significant(v: float, digits: int) -> float:
    """``v`` rounded up to ``digits`` significant decimal digits.

    Parameters
    ----------
    v : float
        The value (its shortest ``repr`` is what is rounded, so the result does not depend on the
        machine).
    digits : int
        Significant decimal digits of the result.

    Returns
    -------
    float
        The least number of ``digits`` significant digits that is ≥ ``v``.
    """
    d = decimal.Decimal(repr(float(v)))
    q = decimal.Decimal(1).scaleb(d.adjusted() - digits + 1)
    return float(d.quantize(q, rounding=decimal.ROUND_CEILING))
