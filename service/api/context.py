"""The collaborators of one app (settings, store, keys, metrics, worker probe, document
sandbox), reached from a request through ``app.state`` so that two apps in one process share
nothing."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Annotated

from fastapi import Depends, Request

from service.api.auth import KeyRing
from service.api.metrics import ServiceMetrics
from service.outage import OutageLog
from service.sandbox import DocumentSandbox
from service.settings import Settings
from service.store.store import Store


@dataclass(frozen=True)
class ServiceContext:
    """What the routers of one app work with.

    Attributes:
        settings: the service's settings.
        store: the job store.
        keyring: the configured API keys.
        metrics: this app's Prometheus registry and instruments.
        workers_alive: live local worker processes, for /readyz; None when this process does not
            manage workers.
        sandbox: where URDFs and meshes are parsed (:mod:`service.sandbox`).
        store_outage: logs one line when the store stops answering requests, one when it is
            back (:mod:`service.outage`).
    """

    settings: Settings
    store: Store
    keyring: KeyRing
    metrics: ServiceMetrics
    workers_alive: Callable[[], int] | None
    sandbox: DocumentSandbox
    store_outage: OutageLog = field(
        default_factory=lambda: OutageLog(logging.getLogger("cellplace.api"), "the store")
    )


async def service_context(request: Request) -> ServiceContext:
    """The context of the app serving ``request`` (a coroutine: no thread-pool hop)."""
    ctx: ServiceContext = request.app.state.cellplace
    return ctx


def root_path(request: Request) -> str:
    """The prefix the app is mounted under ("" normally), for links and Location headers."""
    return str(request.scope.get("root_path", "")).rstrip("/")


#: A route parameter that is the app's :class:`ServiceContext`.
Context = Annotated[ServiceContext, Depends(service_context)]

__all__ = ["Context", "ServiceContext", "root_path", "service_context"]
