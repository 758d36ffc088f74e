"""The collaborators of one app (settings, store, queue, keys, metrics, worker probe, document
sandbox), reached from a request through ``app.state`` so that two apps in one process share
nothing."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Annotated

from fastapi import Depends, Request

from service.api.auth import KeyRing
from service.api.metrics import ServiceMetrics
from service.api.share import ShareTokens
from service.outage import OutageLog
from service.queue import JobQueue
from service.sandbox import DocumentSandbox
from service.settings import Settings
from service.store.store import Store

#: The name of the share tokens' secret in the store's ``secrets`` table.
SHARE_SECRET_NAME = "share-token-hmac"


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
        queue: how jobs reach workers (:mod:`service.queue`): told of each new job and cancel.
        store_outage: logs one line when the store stops answering requests, one when it is
            back (:mod:`service.outage`).
    """

    settings: Settings
    store: Store
    keyring: KeyRing
    metrics: ServiceMetrics
    workers_alive: Callable[[], int] | None
    sandbox: DocumentSandbox
    queue: JobQueue
    store_outage: OutageLog = field(
        default_factory=lambda: OutageLog(logging.getLogger("cellplace.api"), "the store")
    )
    _share: list[ShareTokens] = field(default_factory=list, repr=False)
    _share_lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def share_tokens(self) -> ShareTokens | None:
        """The share tokens of a keyed service (None when open: its plain links work).

        The secret is the settings' ``share_secret`` or the store's own (made on first use and
        kept there), read once per process; a store that does not answer raises as any read.
        """
        if self.keyring.open:
            return None
        with self._share_lock:
            if not self._share:
                configured = self.settings.share_secret
                secret = (
                    configured.get_secret_value().encode("utf-8")
                    if configured is not None
                    else self.store.server_secret(SHARE_SECRET_NAME)
                )
                self._share.append(ShareTokens(secret, self.settings.share_token_ttl_s))
            return self._share[0]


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
