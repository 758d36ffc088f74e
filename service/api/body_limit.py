"""Request body limit, enforced while the body streams in (a pure ASGI middleware).

uvicorn sets no limit on request bodies (docs/architecture.md), so without one a client could make the
service buffer gigabytes. This middleware answers 413 with a problem body:

* at once, without reading anything, when ``Content-Length`` announces more than the limit;
* as soon as the bytes received exceed the limit, for a chunked body or one whose
  ``Content-Length`` lied: the application's ``receive`` raises :class:`BodyTooLarge`, whatever
  the application answers to that is discarded, and the 413 goes out instead. Nothing after the
  offending chunk is read.

It is a plain ASGI callable rather than Starlette's ``BaseHTTPMiddleware``, which would read
the body through its own stream and cannot stop a request part-way.

A JSON body is bounded in a second way: by the number of values it holds, counted while it
streams in as its commas and opening brackets (``bytes.count``, a few ms for 30 MB; strings are
counted too, so the count can only be too high). Parsing costs memory per value, not per byte:
a 21.5 MB job of 200,000 path frames took +500 MB and 13 s to parse before the schema's
2,000-frame limit could refuse it. The largest job the schema accepts (2,000 frames, 256
boxes, 64 branches) holds about 30,000 values; beyond :data:`MAX_JSON_VALUES` the body is
refused with a 413 problem (``too-many-values``) before any JSON parser sees it. A mesh is one
value (a base64 string), so this bounds the structure, not the mesh.

The problem's ``detail`` advises what helps on the route that was refused (:func:`advice`): a
job names large meshes by ``part.mesh_id`` after uploading them once with ``POST /v1/meshes``;
a mesh upload is that upload already, so it is told the limit, the setting that raises it and
how to make the file smaller.
"""

from __future__ import annotations

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.api.media_types import is_json
from service.api.problems import problem_body, problem_type, send_problem

#: The setting that sets the limit (service.settings.Settings.max_body_bytes).
LIMIT_SETTING = "CELLPLACE_MAX_BODY_BYTES"

#: Most JSON values (commas plus opening brackets) a body may hold.
MAX_JSON_VALUES = 100_000

#: The routes whose bodies the advice is specific to.
JOBS_PATH = "/v1/jobs"
MESHES_PATH = "/v1/meshes"


def route_path(scope: Scope) -> str:
    """The request path without the prefix the app is mounted under (``root_path``), which
    servers may or may not include in ``path``."""
    path: str = scope.get("path", "")
    root = scope.get("root_path", "")
    if root and path.startswith(root) and path[len(root) : len(root) + 1] in ("", "/"):
        return path[len(root) :]
    return path


def advice(method: str, path: str, limit: int) -> str:
    """What a client refused with 413 on ``method path`` can do about it.

    Args:
        method: the request method.
        path: the request path without ``root_path`` (:func:`route_path`).
        limit: the limit in force, bytes.
    """
    raise_it = f"the service's {LIMIT_SETTING} setting raises it"
    if method == "POST" and path == MESHES_PATH:
        return (
            f"a mesh upload is at most {limit} bytes ({raise_it}); the same mesh as binary STL "
            "is several times smaller than as ASCII STL or OBJ"
        )
    if method == "POST" and path == JOBS_PATH:
        return (
            f"at most {limit} bytes are accepted ({LIMIT_SETTING}); upload large meshes once with "
            f"POST {MESHES_PATH} and name them in the job by part.mesh_id"
        )
    return f"at most {limit} bytes are accepted ({raise_it})"


class BodyTooLarge(Exception):
    """Raised from ``receive`` once more than the limit has arrived."""

    def __init__(self, limit: int, received: int) -> None:
        super().__init__(f"request body over {limit} bytes ({received} received)")
        self.limit = limit
        self.received = received


def _declared_length(scope: Scope) -> int | None:
    for name, value in scope.get("headers", ()):
        if name == b"content-length":
            try:
                return int(value)
            except ValueError:
                return None
    return None


def _is_json(scope: Scope) -> bool:
    for name, value in scope.get("headers", ()):
        if name == b"content-type":
            return is_json(value.decode("latin-1"))
    return False


def json_values(chunk: bytes) -> int:
    """An upper bound of the JSON values that begin in ``chunk``: its commas and opening
    brackets (each value but the first of a container follows a comma; containers open)."""
    return chunk.count(b",") + chunk.count(b"[") + chunk.count(b"{")


class BodyLimitMiddleware:
    """Refuse request bodies over ``max_body_bytes``, and JSON bodies of more than
    ``max_json_values`` values, with a 413 problem (see module doc)."""

    def __init__(
        self, app: ASGIApp, max_body_bytes: int, max_json_values: int = MAX_JSON_VALUES
    ) -> None:
        if max_body_bytes <= 0:
            raise ValueError(f"max_body_bytes must be positive, got {max_body_bytes}")
        if max_json_values <= 0:
            raise ValueError(f"max_json_values must be positive, got {max_json_values}")
        self.app = app
        self.max_body_bytes = max_body_bytes
        self.max_json_values = max_json_values

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limit = self.max_body_bytes
        declared = _declared_length(scope)
        if declared is not None and declared > limit:
            await self._refuse(scope, send, f"Content-Length is {declared} bytes")
            return

        received = 0
        values = 0
        count_values = _is_json(scope)
        exceeded = False
        too_many_values = False
        response_started = False

        async def limited_receive() -> Message:
            nonlocal received, values, exceeded, too_many_values
            if exceeded:
                raise BodyTooLarge(limit, received)
            message = await receive()
            if message["type"] == "http.request":
                chunk = message.get("body", b"")
                received += len(chunk)
                if count_values:
                    values += json_values(chunk)
                    too_many_values = values > self.max_json_values
                if received > limit or too_many_values:
                    exceeded = True
                    raise BodyTooLarge(limit, received)
            return message

        async def guarded_send(message: Message) -> None:
            nonlocal response_started
            if exceeded and not response_started:
                return  # the application's answer to a body it never got whole; ours replaces it
            if message["type"] == "http.response.start":
                response_started = True
            await send(message)

        try:
            await self.app(scope, limited_receive, guarded_send)
        except Exception:
            if not exceeded:
                raise
        if exceeded and not response_started:
            if too_many_values:
                await self._refuse_values(scope, send, received)
            else:
                await self._refuse(scope, send, f"more than {limit} bytes arrived")

    async def _refuse(self, scope: Scope, send: Send, what: str) -> None:
        hint = advice(scope.get("method", ""), route_path(scope), self.max_body_bytes)
        body = problem_body(
            scope.get("root_path", "") + scope.get("path", ""),
            413,
            f"request body too large: {what}; {hint}",
            type_=problem_type("body-too-large"),
            title="Request body too large",
            extensions={"max_body_bytes": self.max_body_bytes},
        )
        await self._send_413(send, body)

    async def _refuse_values(self, scope: Scope, send: Send, received: int) -> None:
        body = problem_body(
            scope.get("root_path", "") + scope.get("path", ""),
            413,
            f"the JSON body holds more than {self.max_json_values} values (its first {received} "
            "bytes, counted by commas and brackets), far more than any valid request: a job has "
            "at most 2000 path frames and 256 environment boxes; split a longer path into jobs",
            type_=problem_type("too-many-values"),
            title="Request body too large",
            extensions={"max_json_values": self.max_json_values},
        )
        await self._send_413(send, body)

    @staticmethod
    async def _send_413(send: Send, body: dict[str, object]) -> None:
        # The rest of the body is not read: the connection cannot be reused.
        await send_problem(send, body, [(b"connection", b"close")])


__all__ = ["LIMIT_SETTING", "BodyLimitMiddleware", "BodyTooLarge", "advice", "route_path"]
