"""API keys: the ``X-API-Key`` header, one tenant per key.

Keys come from :attr:`service.settings.Settings.api_keys`. A presented key is compared in
constant time (:func:`hmac.compare_digest`) with every configured key, all of them, so the time
taken says nothing about which key or how much of it matched. A key's tenant is ``t_`` and the
first 16 hex digits of the key's SHA-256: stable across restarts, and the key itself is never
stored. With no key configured the service is open: every request is the tenant ``public``.
"""

from __future__ import annotations

import hashlib
import hmac
from collections.abc import Sequence
from typing import Annotated

from fastapi import Depends, Request, Security
from fastapi.security import APIKeyHeader
from pydantic import SecretStr

from service.api.problems import ProblemError

#: The header that carries the key.
API_KEY_HEADER = "X-API-Key"
#: The one tenant of an open service (no keys configured).
PUBLIC_TENANT = "public"
#: Name of the security scheme in the OpenAPI document.
SECURITY_SCHEME = "ApiKeyAuth"

#: Declares the header in OpenAPI; the check itself is :func:`authenticated_tenant`.
api_key_header = APIKeyHeader(
    name=API_KEY_HEADER,
    scheme_name=SECURITY_SCHEME,
    description=(
        "An API key from the service's CELLPLACE_API_KEYS. Each key is a tenant and sees only "
        "its own jobs, meshes and robots. A service started without keys is open (one tenant, "
        "'public'), ignores this header and binds to localhost."
    ),
    auto_error=False,
)


def tenant_of_key(key: str) -> str:
    """The tenant id of an API key: ``t_`` + the first 16 hex digits of its SHA-256."""
    return "t_" + hashlib.sha256(key.encode("utf-8")).hexdigest()[:16]


class KeyRing:
    """The configured keys, and the tenant of a presented one."""

    def __init__(self, keys: Sequence[SecretStr]) -> None:
        self._keys = [k.get_secret_value().encode("utf-8") for k in keys]

    @property
    def open(self) -> bool:
        """True when no key is configured (every request is the tenant ``public``)."""
        return not self._keys

    def tenants(self) -> list[str]:
        """Every tenant this service can have."""
        if self.open:
            return [PUBLIC_TENANT]
        return [tenant_of_key(k.decode("utf-8")) for k in self._keys]

    def tenant(self, presented: str) -> str | None:
        """The tenant of ``presented``, or None when it is no configured key.

        Compares with every key, without stopping at a match.
        """
        candidate = presented.encode("utf-8", errors="surrogateescape")
        matched = False
        for key in self._keys:
            matched |= hmac.compare_digest(candidate, key)
        return tenant_of_key(presented) if matched else None


def _unauthorized(detail: str) -> ProblemError:
    return ProblemError(
        401,
        detail,
        slug="unauthorized",
        title="Unauthorized",
        headers={"WWW-Authenticate": f'ApiKey header="{API_KEY_HEADER}"'},
    )


def authenticated_tenant(
    request: Request, api_key: Annotated[str | None, Security(api_key_header)] = None
) -> str:
    """The tenant of the request; a 401 problem when keys are configured and the key is missing
    or wrong."""
    keyring: KeyRing = request.app.state.cellplace.keyring
    if keyring.open:
        return PUBLIC_TENANT
    if not api_key:
        raise _unauthorized(f"this service needs an API key in the {API_KEY_HEADER} header")
    tenant = keyring.tenant(api_key)
    if tenant is None:
        raise _unauthorized(f"the {API_KEY_HEADER} header does not hold a valid API key")
    return tenant


#: A route parameter that is the authenticated tenant id.
Tenant = Annotated[str, Depends(authenticated_tenant)]

__all__ = [
    "API_KEY_HEADER",
    "PUBLIC_TENANT",
    "SECURITY_SCHEME",
    "KeyRing",
    "Tenant",
    "api_key_header",
    "authenticated_tenant",
    "tenant_of_key",
]
