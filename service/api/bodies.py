"""JSON request bodies validated strictly, exactly as their JSON Schema in the contract says.

FastAPI validates bodies in pydantic's lax mode, which takes ``false`` for a number and ``"3"``
for an integer; the OpenAPI document promises JSON types, and schemathesis holds us to it. So
an operation declares its body model for the document (FastAPI's body parameter) and reads the
value it works with from :func:`strict_body`, which validates the same bytes with
``model_validate_json(..., strict=True)``. Errors of a job body are named by
:func:`schemas.job.validation_errors`, as ``cellplace solve`` names them.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from typing import TypeVar

from fastapi import Request
from pydantic import BaseModel, ValidationError

from schemas.job import Job, validation_errors
from service.api.problems import dotted_field, invalid_input, plain_message

M = TypeVar("M", bound=BaseModel)


def strict_body(model: type[M], what: str) -> Callable[[Request], Awaitable[M]]:
    """A dependency that returns the request body as ``model``, validated strictly.

    Args:
        model: the body's pydantic model.
        what: how a problem names the body ("job", "robot").

    Raises:
        ProblemError: 422 listing every offending field.
    """

    async def read(request: Request) -> M:
        raw = await request.body()  # already read (and cached) by FastAPI for the body field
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


__all__ = ["strict_body"]
