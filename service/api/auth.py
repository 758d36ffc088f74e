"""API keys: one tenant per key, presented as ``X-API-Key: <key>`` or ``Authorization: Bearer <key>``.

Keys come from :attr:`service.settings.Settings.api_keys`. A presented key is compared in
constant time (:func:`hmac.compare_digest`) with every configured key, all of them, so the time
taken says nothing about which key or how much of it matched. A key's tenant is ``t_`` and the
first 16 hex digits of the key's SHA-256: stable across restarts, and the key itself is never
stored. With no key configured the service is open: every request is the tenant ``public``, and
neither header is read.

Two headers, because clients differ: curl users and the CLI send ``X-API-Key``; generated
clients (openapi-python-client's ``AuthenticatedClient``, most OpenAPI generators) send
``Authorization: Bearer <token>`` by default. Both are declared as security schemes in the
OpenAPI document, as alternatives. The rules of a keyed service:

* the key is read from ``X-API-Key`` or from ``Authorization: Bearer <key>``; the tenant is
  the same whichever header carries it;
* an ``Authorization`` header that is not ``Bearer <key>`` (another scheme, no key, a key with
  spaces) is a 401 problem saying what is expected, unless ``X-API-Key`` carries the key: then
  a non-Bearer ``Authorization`` belongs to something else (a proxy's Basic auth) and is left
  alone;
* both headers with different keys is a 401 problem (which tenant was meant cannot be told);
* every 401 names the header at fault in ``errors`` and offers both challenges in
  ``WWW-Authenticate``.
"""

from __future__ import annotations

import hashlib
import hmac
import re
from collections.abc import Sequence
from typing import Annotated

from fastapi import Depends, Request, Security
from fastapi.openapi.models import HTTPBearer as HTTPBearerModel
from fastapi.security import APIKeyHeader
from fastapi.security.base import SecurityBase
from pydantic import SecretStr

from service.api.problems import ProblemError

#: The header that carries the key.
API_KEY_HEADER = "X-API-Key"
#: The standard header that carries it as a bearer token (RFC 6750 sec. 2.1).
AUTHORIZATION_HEADER = "Authorization"
#: The one tenant of an open service (no keys configured).
PUBLIC_TENANT = "public"
#: Name of the ``X-API-Key`` security scheme in the OpenAPI document.
SECURITY_SCHEME = "ApiKeyAuth"
#: Name of the ``Authorization: Bearer`` security scheme in the OpenAPI document.
BEARER_SCHEME = "BearerAuth"
#: Every security scheme an operation accepts (alternatives: any one of them is enough).
SECURITY_SCHEMES = (SECURITY_SCHEME, BEARER_SCHEME)
#: The challenges of a 401 (RFC 9110 sec. 11.6.1: one per accepted scheme).
CHALLENGE = f'Bearer realm="cellplace", ApiKey header="{API_KEY_HEADER}"'

_OPEN_NOTE = (
    "A service started without keys is open (one tenant, 'public'), reads neither header and "
    "binds to localhost."
)

#: Declares ``X-API-Key`` in OpenAPI; the check itself is :func:`authenticated_tenant`.
api_key_header = APIKeyHeader(
    name=API_KEY_HEADER,
    scheme_name=SECURITY_SCHEME,
    description=(
        "An API key from the service's CELLPLACE_API_KEYS, as `X-API-Key: <key>`. Each key is a "
        "tenant and sees only its own jobs, meshes and robots. The same key may be sent as "
        f"`Authorization: Bearer <key>` instead ({BEARER_SCHEME}). {_OPEN_NOTE}"
    ),
    auto_error=False,
)


class BearerHeader(SecurityBase):
    """Declares ``Authorization: Bearer`` in OpenAPI and hands over the raw header.

    FastAPI's own ``HTTPBearer`` answers None for a header that is not ``Bearer <token>``, which
    cannot be told from no header at all; :func:`authenticated_tenant` needs the difference to
    say what was wrong.
    """

    def __init__(self, *, scheme_name: str, description: str) -> None:
        self.model = HTTPBearerModel(description=description)
        self.scheme_name = scheme_name

    async def __call__(self, request: Request) -> str | None:
        """The ``Authorization`` header as sent, or None."""
        return request.headers.get(AUTHORIZATION_HEADER)


#: Declares ``Authorization: Bearer <key>`` in OpenAPI; checked by :func:`authenticated_tenant`.
bearer_header = BearerHeader(
    scheme_name=BEARER_SCHEME,
    description=(
        "The same API key as ApiKeyAuth, as `Authorization: Bearer <key>` (what generated "
        "clients send, e.g. openapi-python-client's `AuthenticatedClient(token=key)`). "
        f"{_OPEN_NOTE}"
    ),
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


def _unauthorized(detail: str, field: str, message: str) -> ProblemError:
    return ProblemError(
        401,
        detail,
        slug="unauthorized",
        title="Unauthorized",
        errors=[{"field": field, "message": message}],
        headers={"WWW-Authenticate": CHALLENGE},
    )


#: An auth-scheme is an RFC 9110 token; anything else is not echoed back.
_TOKEN = re.compile(r"^[!#$%&'*+.^_`|~0-9A-Za-z-]{1,40}$")

_EXPECTED = f"expected `{AUTHORIZATION_HEADER}: Bearer <API key>`"


def bearer_key(authorization: str) -> str:
    """The key of an ``Authorization: Bearer <key>`` header.

    The scheme is case-insensitive (RFC 9110 sec. 11.1); the key is one token without spaces.
    A refusal names the scheme it found when there is one, and never repeats a credential.

    Raises:
        ProblemError: 401 naming ``Authorization``, saying what was found (the scheme, never
            the credentials) and what is expected.
    """
    scheme, _, rest = authorization.strip().partition(" ")
    key = rest.strip()
    if scheme.lower() != "bearer":
        if not scheme:
            found = "an empty header"
        elif not key:  # one word: likely a bare key, which is not echoed
            found = "a value without an auth scheme"
        elif _TOKEN.match(scheme):
            found = f"the scheme '{scheme}'"
        else:
            found = "no auth scheme"
        message = f"{_EXPECTED}; got {found}"
    elif not key:
        message = f"{_EXPECTED}; got 'Bearer' with no key"
    elif any(c.isspace() for c in key):
        message = f"{_EXPECTED}; the key after 'Bearer' has spaces in it"
    else:
        return key
    raise _unauthorized(
        f"the {AUTHORIZATION_HEADER} header is malformed: {message} (or `{API_KEY_HEADER}: "
        "<API key>`)",
        AUTHORIZATION_HEADER,
        message,
    )


def resolve_tenant(keyring: KeyRing, api_key: str | None, authorization: str | None) -> str:
    """The tenant of a request that sent these headers (rules in the module docstring).

    Raises:
        ProblemError: 401 when keys are configured and the key is missing, wrong, sent twice
            with two values, or ``Authorization`` is not ``Bearer <key>``.
    """
    if keyring.open:
        return PUBLIC_TENANT
    bearer: str | None = None
    if authorization is not None:
        is_bearer = authorization.strip().partition(" ")[0].lower() == "bearer"
        if is_bearer or not api_key:
            bearer = bearer_key(authorization)
    if not api_key and bearer is None:
        raise _unauthorized(
            f"this service needs an API key: send `{API_KEY_HEADER}: <key>` or "
            f"`{AUTHORIZATION_HEADER}: Bearer <key>`",
            API_KEY_HEADER,
            f"required (or {AUTHORIZATION_HEADER}: Bearer <key>)",
        )
    if (
        api_key
        and bearer is not None
        and not hmac.compare_digest(
            api_key.encode("utf-8", errors="surrogateescape"),
            bearer.encode("utf-8", errors="surrogateescape"),
        )
    ):
        raise _unauthorized(
            f"the {API_KEY_HEADER} and {AUTHORIZATION_HEADER} headers hold different keys; send "
            "the key in one of them",
            AUTHORIZATION_HEADER,
            f"differs from {API_KEY_HEADER}",
        )
    header, presented = (API_KEY_HEADER, api_key) if api_key else (AUTHORIZATION_HEADER, bearer)
    assert presented is not None
    tenant = keyring.tenant(presented)
    if tenant is None:
        raise _unauthorized(
            f"the {header} header does not hold a valid API key",
            header,
            "not a valid API key",
        )
    return tenant


async def authenticated_tenant(
    request: Request,
    api_key: Annotated[str | None, Security(api_key_header)] = None,
    authorization: Annotated[str | None, Security(bearer_header)] = None,
) -> str:
    """The tenant of the request (:func:`resolve_tenant`). A coroutine, though it never waits:
    FastAPI runs a plain function dependency on its thread pool, and that hop cost more than
    the whole check.

    Raises:
        ProblemError: 401 (see :func:`resolve_tenant`).
    """
    keyring: KeyRing = request.app.state.cellplace.keyring
    return resolve_tenant(keyring, api_key, authorization)


#: A route parameter that is the authenticated tenant id.
Tenant = Annotated[str, Depends(authenticated_tenant)]

__all__ = [
    "API_KEY_HEADER",
    "AUTHORIZATION_HEADER",
    "BEARER_SCHEME",
    "CHALLENGE",
    "PUBLIC_TENANT",
    "SECURITY_SCHEME",
    "SECURITY_SCHEMES",
    "BearerHeader",
    "KeyRing",
    "Tenant",
    "api_key_header",
    "authenticated_tenant",
    "bearer_header",
    "bearer_key",
    "resolve_tenant",
    "tenant_of_key",
]
