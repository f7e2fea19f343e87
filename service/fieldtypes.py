"""Field types of the request models that a query string writes as text.

A vector is ``"x,y,z"`` in a query and ``[x, y, z]`` in a JSON body; a colour ``"r,g,b"``
or ``[r, g, b]``. Each type carries a :class:`TextForm` marker, so that
:func:`service.params.query_dependency` declares its query parameter as text, shows the
syntax, and writes defaults and examples the way a query does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BeforeValidator


_NUMBER = r"\s*[-+]?(\d+(\.\d*)?|\.\d+)([eE][-+]?\d+)?\s*"
_BYTE = r"\s*0*(25[0-5]|2[0-4]\d|1?\d?\d)(\.0*)?\s*"
#: What the OpenAPI document says a query's ``x,y,z`` and ``r,g,b`` look like (the parsers below
#: decide; the patterns describe them for clients: three finite numbers, three integers 0..255).
VEC3_PATTERN = f"^{_NUMBER},{_NUMBER},{_NUMBER}$"
RGB_PATTERN = f"^{_BYTE},{_BYTE},{_BYTE}$"


@dataclass(frozen=True)
class TextForm:
    """Metadata of a field type written as comma-separated text in a query string."""

    syntax: str  # as the parameter's description shows it, e.g. "x,y,z"
    pattern: str  # the text's regular expression, as the OpenAPI document shows it

    @staticmethod
    def format(value: Any) -> str:
        """A value of the type (three numbers) as a query writes it."""
        return ",".join(f"{v:g}" if isinstance(v, float) else str(v) for v in value)


def _parts(value: Any, msg: str) -> list:
    if isinstance(value, str):
        return [p.strip() for p in value.split(",")]
    if isinstance(value, (list, tuple)):
        return list(value)
    raise ValueError(msg)


def parse_vec3(value: Any) -> Any:
    """``"x,y,z"`` (or a sequence of three numbers) -> a tuple of three finite floats."""
    if value is None:
        return None
    msg = "expected x,y,z: three comma-separated numbers"
    parts = _parts(value, msg)
    if len(parts) != 3:
        raise ValueError(f"{msg}, got {len(parts)} values")
    try:
        out = tuple(float(p) for p in parts)
    except (TypeError, ValueError):
        raise ValueError(msg) from None
    if not all(math.isfinite(v) for v in out):
        raise ValueError("coordinates must be finite numbers (no nan or inf)")
    return out


def parse_rgb(value: Any) -> Any:
    """``"r,g,b"`` (or a sequence of three numbers) -> a tuple of three integers in 0..255."""
    if value is None:
        return None
    msg = "expected r,g,b: three integers from 0 to 255"
    parts = _parts(value, msg)
    if len(parts) != 3 or any(isinstance(p, bool) for p in parts):
        raise ValueError(f"{msg}, got {len(parts)} values" if len(parts) != 3 else msg)
    try:
        out = [float(p) for p in parts]
    except (TypeError, ValueError):
        raise ValueError(msg) from None
    if not all(math.isfinite(v) and v.is_integer() and 0 <= v <= 255 for v in out):
        raise ValueError(f"{msg}, got {','.join(str(p) for p in parts)}")
    return tuple(int(v) for v in out)


def _nonzero(v: tuple[float, float, float]) -> tuple[float, float, float]:
    if not any(v):
        raise ValueError("must not be 0,0,0: a direction needs a length")
    return v


#: A point or vector: three finite numbers.
Vec3 = Annotated[tuple[float, float, float], BeforeValidator(parse_vec3), TextForm("x,y,z", VEC3_PATTERN)]
#: A direction (need not be unit length, must not be zero).
Direction = Annotated[tuple[float, float, float], BeforeValidator(parse_vec3), AfterValidator(_nonzero),
                      TextForm("x,y,z", VEC3_PATTERN)]
#: A colour, each component an integer 0..255.
RGB = Annotated[tuple[int, int, int], BeforeValidator(parse_rgb), TextForm("r,g,b", RGB_PATTERN)]

#: The background's word for "no background": the frame gets an alpha channel (its coverage).
TRANSPARENT = "transparent"
BACKGROUND_PATTERN = f"^({TRANSPARENT}|{RGB_PATTERN[1:-1]})$"


def parse_background(value: Any) -> Any:
    """``"transparent"`` as itself, anything else as :func:`parse_rgb` reads a colour."""
    if value == TRANSPARENT:  # exactly, as BACKGROUND_PATTERN says
        return TRANSPARENT
    return parse_rgb(value)


#: A background: a colour, or ``transparent``.
Background = Annotated[tuple[int, int, int] | Literal["transparent"], BeforeValidator(parse_background),
                       TextForm("r,g,b or transparent", BACKGROUND_PATTERN)]
