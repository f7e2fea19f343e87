"""Request models read from a query string: one generic way for every GET route.

:func:`query_dependency` turns a pydantic model into a FastAPI dependency with one query
parameter per field, taking from the field its type, limits, default, description and
examples, so adding a field to the model is the only edit a new parameter needs. A list
field is a repeatable parameter (``?light=..&light=..``); a type written as text
(:class:`~service.fieldtypes.TextForm`, e.g. ``x,y,z``) is declared as a string (its
schema the TextForm's exact grammar) and parsed by the model, validated with
``TEXT_CONTEXT`` (only a query's text may be a vector; a JSON string may not). A Literal of
integers (``samples``) is declared as an int with the Literal's enum. A 422 names each bad
field by its ``loc`` (``query.light.0``).
"""

from __future__ import annotations

import inspect
import types
from typing import Annotated, Any, Callable, Literal, TypeVar, Union, get_args, get_origin

from annotated_types import BaseMetadata
from fastapi import Query
from fastapi.exceptions import RequestValidationError
from pydantic import BaseModel, ValidationError, WithJsonSchema
from pydantic.fields import FieldInfo

from .fieldtypes import TEXT_CONTEXT, TextForm

Model = TypeVar("Model", bound=BaseModel)


def validation_error(exc: ValidationError, where: str) -> RequestValidationError:
    """A pydantic error on a request model, as FastAPI's own 422 (each loc prefixed by ``where``)."""
    return RequestValidationError([
        {**err, "loc": (where, *err["loc"])}
        for err in exc.errors(include_url=False, include_context=False, include_input=False)
    ])


def _text_form(tp: Any) -> TextForm | None:
    """The TextForm marker of a type, looking through Optional, list and Annotated."""
    if get_origin(tp) is Annotated:
        base, *meta = get_args(tp)
        return next((m for m in meta if isinstance(m, TextForm)), None) or _text_form(base)
    return next((f for f in map(_text_form, get_args(tp)) if f is not None), None)


def _query_type(tp: Any) -> Any:
    """The type a query parameter declares for a field of type ``tp`` that holds a type written
    as text: that type replaced by ``str`` (FastAPI would read a tuple as a repeated parameter),
    the rest kept (Optional, list). Metadata is dropped: the model validates the text."""
    if get_origin(tp) is Annotated:
        base, *meta = get_args(tp)
        form = next((m for m in meta if isinstance(m, TextForm)), None)
        if form is not None:  # the pattern documents the text; the model, not FastAPI, validates it
            return Annotated[str, WithJsonSchema(form.schema())]
        return _query_type(base)
    if get_origin(tp) in (Union, types.UnionType):
        return Union[tuple(_query_type(a) for a in get_args(tp))]
    if get_origin(tp) is list:
        return list[_query_type(get_args(tp)[0])]
    return tp


def _int_literal(tp: Any) -> tuple[int, ...] | None:
    """The values of ``Literal[1, 2, ...]`` (integers only), else None."""
    if get_origin(tp) is Literal:
        values = get_args(tp)
        if values and all(type(v) is int for v in values):
            return values
    return None


def _as_query_text(value: Any, form: TextForm | None, is_list: bool) -> Any:
    if value is None or form is None:
        return value
    return [form.format(v) for v in value] if is_list else form.format(value)


def _parameter(name: str, field: FieldInfo) -> inspect.Parameter:
    # pydantic keeps a field's outer Annotated metadata (validators, TextForm) in field.metadata
    full = Annotated[(field.annotation, *field.metadata)] if field.metadata else field.annotation
    form = _text_form(full)
    is_list = list in {get_origin(a) for a in (field.annotation, *get_args(field.annotation))}
    description = field.description or ""
    if form is not None:
        description += f"; written `{form.syntax}`" + (", once per parameter" if is_list else "")
    query = Query(description=description,
                  examples=[_as_query_text(e, form, is_list) for e in field.examples or ()] or None,
                  json_schema_extra=field.json_schema_extra)
    values = _int_literal(field.annotation)
    if values is not None:
        # A query's text is never the integer a Literal of integers holds ("4" is not 4): read it
        # as an int, documented as the Literal's enum; the model then checks it is one of them.
        annotation = Annotated[int, WithJsonSchema({"type": "integer", "enum": list(values)}), query]
    elif form is None:
        annotation = Annotated[(field.annotation, *field.metadata, query)]
    else:  # declared as text, with the field's limits only (a list's length): the model parses the text
        limits = [m for m in field.metadata if isinstance(m, BaseMetadata)]
        annotation = Annotated[(_query_type(full), *limits, query)]
    return inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY,
                             default=_as_query_text(field.default, form, is_list), annotation=annotation)


def query_dependency(model: type[Model]) -> Callable[..., Model]:
    """A FastAPI dependency reading ``model`` from the query string (see the module docstring)."""

    async def from_query(**values: Any) -> Model:  # no I/O: on the loop, no thread hop (service.deps)
        try:
            return model.model_validate(values, context=TEXT_CONTEXT)
        except ValidationError as e:
            raise validation_error(e, "query") from None

    from_query.__signature__ = inspect.Signature(  # what FastAPI reads the parameters from
        [_parameter(name, field) for name, field in model.model_fields.items()], return_annotation=model)
    from_query.__name__ = f"{model.__name__}_from_query"
    return from_query
