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
