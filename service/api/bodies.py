"""JSON request bodies validated strictly, exactly as their JSON Schema in the contract says.

FastAPI validates bodies in pydantic's lax mode, which takes ``false`` for a number and ``"3"``
for an integer; the OpenAPI document promises JSON types, and schemathesis holds us to it. So
an operation declares its body model for the document (FastAPI's body parameter) and reads the
value it works with from :func:`strict_body`, which validates the same bytes with
``model_validate_json(..., strict=True)``. Errors of a job body are named by
:func:`schemas.job.validation_errors`, as ``cellplace solve`` names them.

Before the JSON, the text: a JSON body must be UTF-8 without a byte order mark (RFC 8259
sec. 8.1; ``application/json`` has no ``charset`` parameter). Python's ``json.loads``, which
FastAPI decodes with, also guesses UTF-16 and UTF-32 and skips a BOM, so some bodies that are
not UTF-8 reach the route and others fail inside FastAPI; :func:`json_text_error` says what is
wrong with either, and both become the same 422 problem (field ``""``, the body) on every JSON
route (:mod:`service.api.problems`).
"""

from __future__ import annotations

import codecs
from collections.abc import Awaitable, Callable
from typing import TypeVar

from fastapi import Request
from pydantic import BaseModel, ValidationError

from schemas.job import Job, validation_errors
from service.api.problems import (
    dotted_field,
    invalid_body,
    invalid_input,
    name_body,
    plain_message,
)

M = TypeVar("M", bound=BaseModel)

#: What a client should do about a body that is not UTF-8.
_SEND_UTF8 = "a JSON body must be UTF-8 (RFC 8259 sec. 8.1)"

#: Byte order marks, longest first (the UTF-32 LE mark starts with the UTF-16 LE one).
_BOMS = (
    (codecs.BOM_UTF32_LE, "UTF-32"),
    (codecs.BOM_UTF32_BE, "UTF-32"),
    (codecs.BOM_UTF8, "UTF-8"),
    (codecs.BOM_UTF16_LE, "UTF-16"),
    (codecs.BOM_UTF16_BE, "UTF-16"),
)

#: The message of a request without a body (the same as FastAPI's missing body, reworded).
MISSING_BODY = "the request body is missing"


def json_text_error(raw: bytes) -> str | None:
    """Why ``raw`` cannot be a JSON text on the wire (not UTF-8, a BOM, NUL bytes); None if it
    is UTF-8 text (whether that text is JSON is the parser's to say).

    NUL bytes are valid UTF-8 but can appear in no JSON text (control characters must be
    escaped), and they are what UTF-16 or UTF-32 without a BOM look like.
    """
    for bom, encoding in _BOMS:
        if raw.startswith(bom):
            if encoding == "UTF-8":
                return (
                    f"the body starts with a byte order mark (EF BB BF); {_SEND_UTF8}, without one"
                )
            return f"not UTF-8: the body starts with a {encoding} byte order mark; {_SEND_UTF8}"
    nul = raw.find(b"\0")
    if nul >= 0:
        return (
            f"not UTF-8: the body has a NUL byte at offset {nul}, as UTF-16 or UTF-32 text "
            f"would; {_SEND_UTF8}"
        )
    try:
        raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        return (
            f"not UTF-8: byte 0x{raw[exc.start]:02x} at offset {exc.start} ({exc.reason}); "
            f"{_SEND_UTF8}"
        )
    return None


def strict_body(model: type[M], what: str) -> Callable[[Request], Awaitable[M]]:
    """A dependency that returns the request body as ``model``, validated strictly.

    Args:
        model: the body's pydantic model.
        what: how a problem names the body ("job", "robot"); every problem about this model's
            bodies, wherever it is raised, is titled "Invalid <what>".

    Raises:
        ProblemError: 422 listing every offending field; field ``""`` (the body) when the body
            is missing, not UTF-8 or not JSON.
    """
    name_body(model, what)

    async def read(request: Request) -> M:
        raw = await request.body()  # already read (and cached) by FastAPI for the body field
        if not raw:
            raise invalid_body(MISSING_BODY, what=what)
        text_error = json_text_error(raw)
        if text_error is not None:
            raise invalid_body(text_error, what=what)
        try:
            return model.model_validate_json(raw, strict=True)
        except ValidationError as exc:
            if model is Job:
                errors = validation_errors(exc)
            else:
                errors = [
                    {"field": dotted_field(tuple(e["loc"])), "message": plain_message(e)}
                    for e in exc.errors(include_url=False)
                ]
            raise invalid_input(errors, what=what) from None

    read.__name__ = f"strict_{model.__name__.lower()}_body"
    return read


__all__ = ["MISSING_BODY", "json_text_error", "strict_body"]
