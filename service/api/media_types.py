"""Content-Type of request bodies: an operation names the media types it reads, anything else is
a 415 problem (rather than FastAPI's default of trying to read it and failing validation)."""

from __future__ import annotations

import email.message
from collections.abc import Callable, Coroutine

from fastapi import Request

from service.api.problems import ProblemError


def _media_type(header: str) -> tuple[str, str]:
    message = email.message.Message()
    message["content-type"] = header
    return message.get_content_maintype(), message.get_content_subtype()


def is_json(header: str) -> bool:
    """``header`` (a Content-Type) names JSON: ``application/json`` or ``application/*+json``,
    the media types FastAPI decodes as JSON."""
    if not header:
        return False
    main, sub = _media_type(header)
    return main == "application" and (sub == "json" or sub.endswith("+json"))


def _is_multipart_form(header: str) -> bool:
    return _media_type(header) == ("multipart", "form-data")


def _requirement(
    name: str, accepts: Callable[[str], bool]
) -> Callable[[Request], Coroutine[None, None, None]]:
    async def require(request: Request) -> None:  # a coroutine: no thread-pool hop
        header = request.headers.get("content-type")
        if header is None or not accepts(header):
            got = f"Content-Type '{header}'" if header else "no Content-Type"
            raise ProblemError(
                415,
                f"this operation reads {name}; the request has {got}",
                slug="unsupported-media-type",
                title="Unsupported media type",
                errors=[{"field": "Content-Type", "message": f"expected {name}"}],
            )

    require.__name__ = f"require_{name.replace('/', '_').replace('-', '_')}"
    return require


#: Dependency: the body must be JSON (``application/json`` or ``application/*+json``).
require_json = _requirement("application/json", is_json)
#: Dependency: the body must be a multipart form (a file upload).
require_multipart = _requirement("multipart/form-data", _is_multipart_form)

__all__ = ["is_json", "require_json", "require_multipart"]
