"""Input checks shared by the engine's public classes (each raises its own error type)."""
from __future__ import annotations

import numpy as np


def finite_vector(v, what: str, error: type[ValueError], n: int = 3) -> np.ndarray:
    """``v`` as n finite float64 values, or ``error`` naming ``what``."""
    try:
        a = np.asarray(v, dtype=np.float64).reshape(n)
    except (TypeError, ValueError):
        raise error(f"{what} must be {n} numbers, got {v!r}") from None
    if not np.isfinite(a).all():
        raise error(f"{what} must be finite, got {a.tolist()}")
    return a


#: Largest coordinate a point (a camera's eye or target, a point light) may have: far beyond any
#: scene, yet the differences and squared distances of such points stay finite in float64
#: (2e100 squared is 4e200), where 1e308 would overflow to inf and shade NaN.
MAX_COORDINATE = 1e100


def bounded_point(v, what: str, error: type[ValueError]) -> np.ndarray:
    """A finite point within ``MAX_COORDINATE`` on every axis, or ``error`` naming ``what``."""
    a = finite_vector(v, what, error)
    if np.abs(a).max() > MAX_COORDINATE:
        raise error(f"{what} must lie within {MAX_COORDINATE:g} of the origin on every axis, got {a.tolist()}")
    return a


def scaled_direction(v, what: str, error: type[ValueError]) -> np.ndarray:
    """A non-zero direction scaled so its largest component is +-1: the same direction, and
    its norm cannot overflow (that of 1e300,1e300,0 is inf, which would normalise it to 0)."""
    a = finite_vector(v, what, error)
    m = float(np.abs(a).max())
    if not m > 0:
        raise error(f"{what} must not be zero")
    return a / m
