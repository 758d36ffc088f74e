"""Untrusted documents parsed through the app's document sandbox, with the answers as problems.

The routes that take a URDF or a mesh (``POST /v1/robots``, ``POST /v1/meshes``, a job that
carries or names one) call :func:`run_sandboxed`; what the sandbox says becomes:

* the task refused the document: a 422 problem naming the field;
* the parser crashed or ran out of memory or time: a 422 problem naming the field and saying
  what happened (the document did it, and the same document would do it again);
* every parser is busy: a 503 problem with ``Retry-After``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from service.api.problems import ProblemError, invalid_input
from service.sandbox import DocumentSandbox, SandboxBusy, SandboxFailure, TaskRefused


def run_sandboxed(
    sandbox: DocumentSandbox,
    task: str,
    args: Mapping[str, Any],
    blob: bytes | None = None,
    *,
    field: str,
    what: str,
    rename: Callable[[str], str] = lambda name: name,
) -> dict[str, Any]:
    """The answer of ``task`` in the sandbox, or the problem that says why there is none.

    Args:
        sandbox: the app's document sandbox.
        task: the task's name (:data:`service.documents.TASKS`).
        args: its JSON arguments; ``blob``: its bytes.
        field: the field a crash or time-out is blamed on (``urdf``, ``file``, ``robot.urdf``).
        what: how the problem's title names the input ("robot", "mesh", "job").
        rename: maps a refusal's field to the request's naming.

    Raises:
        ProblemError: 422 (refused, or the parser died) or 503 (busy).
    """
    try:
        return sandbox.call(task, args, blob)
    except TaskRefused as exc:
        raise invalid_input(
            [{"field": rename(exc.field), "message": exc.message}], what=what
        ) from None
    except SandboxFailure as exc:
        raise invalid_input(
            [
                {
                    "field": field,
                    "message": f"could not be parsed within the service's limits: {exc.reason}",
                }
            ],
            what=what,
        ) from None
    except SandboxBusy as exc:
        raise ProblemError(
            503,
            f"{exc}; the service parses at most {exc.processes} URDF or mesh documents at once",
            slug="parsers-busy",
            title="Document parsers busy",
            headers={"Retry-After": str(exc.retry_after_s)},
        ) from None


__all__ = ["run_sandboxed"]
