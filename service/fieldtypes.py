"""Field types of the request models that a query string writes as text.

A vector is ``"x,y,z"`` in a query and ``[x, y, z]`` in a JSON body; a colour ``"r,g,b"``
or ``[r, g, b]``. Each type carries a :class:`TextForm` marker, so that
:func:`service.params.query_dependency` declares its query parameter as text, shows the
syntax, and writes defaults and examples the way a query does.

The OpenAPI document is exact about them (issue 31): the text a query may send is what the
marker's regular expression matches, no more (the parser checks it first), and each
grammar bounds its numbers so that every text it matches means a value the engine takes
(finite; a point within ``MAX_COORDINATE``; a direction that is not zero unless all its
digits are). In a JSON body only numbers are numbers: ``"1"`` or ``true`` is a 422, as the
document's ``number`` and ``integer`` say (the models are strict; see ``service.schemas``).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BeforeValidator, ValidationInfo, WithJsonSchema

#: The validation context of a model read from a query string: vectors and colours come as
#: text there, and only there (a JSON string in a body is not a vector).
TEXT_CONTEXT = {"text": True}

#: The engine's bound on a point's coordinates (``engine._validate.MAX_COORDINATE``).
MAX_COORDINATE = 1e100

_WS = r"[\t\n\v\f\r ]*"  # ASCII whitespace, spelled out: `\s` is not the same set in Python and ECMA


def _number(int_digits: int, exponent: str) -> str:
    """A decimal number of at most ``int_digits`` integer digits (leading zeros aside) and at
    most 100 fraction digits, or one digit and a fraction with an ``exponent``: as its caps
    make it, finite, and not zero unless every digit is (at least 1e-199 in size)."""
    frac = r"(?:\.[0-9]{0,100})?"
    return (rf"[-+]?(?:0*[0-9]{{1,{int_digits}}}{frac}|\.[0-9]{{1,100}}"
            rf"|(?:0*[0-9]{frac}|\.[0-9]{{1,100}})[eE]{exponent})")


#: A point's coordinate: under 1e100 in size (exponents of at most two digits).
POINT_NUMBER = _number(100, r"[-+]?[0-9]{1,2}")
#: A direction's component: any finite size (exponents up to +307, down to -99).
DIRECTION_NUMBER = _number(300, r"(?:\+?(?:[0-9]{1,2}|[12][0-9]{2}|30[0-7])|-[0-9]{1,2})")
#: Zero, however spelled.
ZERO_NUMBER = r"[-+]?(?:0+(?:\.0*)?|\.0+)(?:[eE][-+]?[0-9]+)?"
#: A colour's component: an integer 0..255, maybe written with a point and zeros after it.
BYTE_NUMBER = r"0*(?:25[0-5]|2[0-4][0-9]|1?[0-9]?[0-9])(?:\.0*)?"


def _three(number: str) -> str:
    item = f"{_WS}{number}{_WS}"
    return f"^{item},{item},{item}$"


VEC3_PATTERN = _three(POINT_NUMBER)
DIRECTION_PATTERN = _three(DIRECTION_NUMBER)
ZERO3_PATTERN = _three(ZERO_NUMBER)
RGB_PATTERN = _three(BYTE_NUMBER)


@dataclass(frozen=True)
class TextForm:
    """Metadata of a field type written as comma-separated text in a query string."""

    syntax: str  # as the parameter's description shows it, e.g. "x,y,z"
    pattern: str  # the text's regular expression, as the OpenAPI document shows it
    not_pattern: str | None = None  # a regular expression the text must not match, if any
    _regex: Any = field(default=None, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "_regex", re.compile(self.pattern))

    def schema(self) -> dict[str, Any]:
        """The JSON schema of the text (what the query parameter's document says)."""
        out: dict[str, Any] = {"type": "string", "pattern": self.pattern}
        if self.not_pattern is not None:
            out["not"] = {"pattern": self.not_pattern}
        return out

    def matches(self, text: str) -> bool:
        return self._regex.fullmatch(text) is not None

    @staticmethod
    def format(value: Any) -> str:
        """A value of the type (three numbers) as a query writes it."""
        return ",".join(f"{v:g}" if isinstance(v, float) else str(v) for v in value)


def _from_text(info: ValidationInfo | None) -> bool:
    return bool(info is not None and info.context and info.context.get("text"))


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _text_parts(value: str, form: TextForm, msg: str) -> list[str]:
    parts = value.split(",")
    if len(parts) != 3:
        raise ValueError(f"{msg}, got {len(parts)} values")
    if not form.matches(value):
        raise ValueError(msg)
    return [p.strip("\t\n\v\f\r ") for p in parts]


def _vec3_parser(form: TextForm, msg: str):
    def parse(value: Any, info: ValidationInfo) -> Any:
        """``"x,y,z"`` from a query (``form``'s grammar), or three JSON numbers -> three finite floats."""
        if value is None:
            return None
        if isinstance(value, str) and _from_text(info):
            return tuple(float(p) for p in _text_parts(value, form, msg))
        if not isinstance(value, (list, tuple)) or not all(map(_is_number, value)):
            raise ValueError("expected [x, y, z]: a list of three numbers")
        if len(value) != 3:
            raise ValueError(f"expected [x, y, z]: a list of three numbers, got {len(value)} values")
        out = tuple(float(v) for v in value)
        if not all(math.isfinite(v) for v in out):
            raise ValueError("coordinates must be finite numbers (no nan or inf)")
        return out

    return parse


def parse_rgb(value: Any, info: ValidationInfo) -> Any:
    """``"r,g,b"`` from a query, or three JSON integers -> a tuple of three integers in 0..255."""
    if value is None:
        return None
    msg = "expected r,g,b: three integers from 0 to 255"
    if isinstance(value, str) and _from_text(info):
        return tuple(int(float(p)) for p in _text_parts(value, _RGB_FORM, msg))
    if not isinstance(value, (list, tuple)) or len(value) != 3 or not all(map(_is_number, value)):
        raise ValueError(f"expected [r, g, b]: three integers from 0 to 255")
    out = [float(v) for v in value]
    if not all(math.isfinite(v) and v.is_integer() and 0 <= v <= 255 for v in out):
        raise ValueError(f"expected [r, g, b]: three integers from 0 to 255, got {list(value)}")
    return tuple(int(v) for v in out)


def _nonzero(v: tuple[float, float, float]) -> tuple[float, float, float]:
    if not any(v):
        raise ValueError("must not be 0,0,0: a direction needs a length")
    return v


def _integral(v: Any) -> Any:
    """A JSON number with no fraction (``2.0``) is an integer, as JSON Schema counts them."""
    if isinstance(v, float) and v.is_integer():
        return int(v)
    return v


def _array(item: dict[str, Any], **extra: Any) -> dict[str, Any]:
    return {"type": "array", "prefixItems": [item] * 3, "minItems": 3, "maxItems": 3, **extra}


_NOT_ZERO = {"not": {"items": {"const": 0}}}
_POINT_FORM = TextForm("x,y,z", VEC3_PATTERN)
_DIRECTION_FORM = TextForm("x,y,z", DIRECTION_PATTERN, ZERO3_PATTERN)
_RGB_FORM = TextForm("r,g,b", RGB_PATTERN)
_POINT_MSG = (f"expected x,y,z: three numbers, a point (an eye, a target, a light position) within "
              f"{MAX_COORDINATE:g} of the origin on every axis, with exponents of at most two digits")
_DIRECTION_MSG = "expected x,y,z: three finite numbers"

#: A point: three numbers within ``MAX_COORDINATE`` (what the engine takes for an eye, a
#: target or a light's position).
Vec3 = Annotated[tuple[float, float, float], BeforeValidator(_vec3_parser(_POINT_FORM, _POINT_MSG)), _POINT_FORM,
                 WithJsonSchema(_array({"type": "number", "minimum": -MAX_COORDINATE, "maximum": MAX_COORDINATE}))]
#: A camera's up vector: three finite numbers, not all zero (the engine checks that: a zero up
#: is the camera's 422, as one along the view is).
Up = Annotated[tuple[float, float, float], BeforeValidator(_vec3_parser(_DIRECTION_FORM, _DIRECTION_MSG)),
               _DIRECTION_FORM, WithJsonSchema(_array({"type": "number"}, **_NOT_ZERO))]
#: A direction (need not be unit length, must not be zero).
Direction = Annotated[tuple[float, float, float], BeforeValidator(_vec3_parser(_DIRECTION_FORM, _DIRECTION_MSG)),
                      AfterValidator(_nonzero), _DIRECTION_FORM,
                      WithJsonSchema(_array({"type": "number"}, **_NOT_ZERO))]
#: A colour, each component an integer 0..255.
RGB = Annotated[tuple[int, int, int], BeforeValidator(parse_rgb), _RGB_FORM,
                WithJsonSchema(_array({"type": "integer", "minimum": 0, "maximum": 255}))]
#: An integer field of a JSON body: ``2.0`` is 2 (JSON Schema's integer), ``"2"`` or ``true`` is not.
Int = Annotated[int, BeforeValidator(_integral)]

#: The background's word for "no background": the frame gets an alpha channel (its coverage).
TRANSPARENT = "transparent"
BACKGROUND_PATTERN = f"^(?:{TRANSPARENT}|{RGB_PATTERN[1:-1]})$"
_BACKGROUND_FORM = TextForm("r,g,b or transparent", BACKGROUND_PATTERN)


def parse_background(value: Any, info: ValidationInfo) -> Any:
    """``"transparent"`` (in a query or a JSON body) as itself, anything else as :func:`parse_rgb`
    reads a colour."""
    if value == TRANSPARENT:  # exactly, as BACKGROUND_PATTERN says
        return TRANSPARENT
    return parse_rgb(value, info)


#: A background: a colour, or ``transparent``.
Background = Annotated[tuple[int, int, int] | Literal["transparent"], BeforeValidator(parse_background),
                       _BACKGROUND_FORM,
                       WithJsonSchema({"anyOf": [_array({"type": "integer", "minimum": 0, "maximum": 255}),
                                                 {"const": TRANSPARENT}]})]
