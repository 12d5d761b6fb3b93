"""Numpy helpers for the 1 kHz path (pure)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


def clip(values: ArrayLike, low: ArrayLike, high: ArrayLike,
         out: np.ndarray | None = None) -> np.ndarray:
    """``np.clip(values, low, high, out=out)`` for ``low <= high``, as its arithmetic:
    ``maximum`` with ``low``, then ``minimum`` with ``high`` (the same values to the bit).
    np.clip's Python wrapper costs ~2 µs a call on a handful of values, the cycle's size.

    :returns: ``out`` (a new array when None).
    """
    out = np.maximum(values, low, out=out)
    return np.minimum(out, high, out=out)


__all__ = ["clip"]
