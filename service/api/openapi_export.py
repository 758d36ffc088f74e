"""Write the committed OpenAPI contract, ``openapi/openapi.json``, from the app.

    python -m service.api.openapi_export            # regenerate openapi/openapi.json
    python -m service.api.openapi_export --check    # exit 1 when the file is out of date

The committed contract describes the keyed deployment, a service with API keys
(CELLPLACE_API_KEYS): every /v1 operation requires a key, as ``X-API-Key`` or as
``Authorization: Bearer``. That is the deployment clients are written against; an open service
(no keys, localhost only) serves its own variant at ``/openapi.json``, the same document with
the key optional (an empty security requirement ``{}`` among the alternatives) and no 401
answers (:func:`service.api.app.build_openapi`).

Besides that one bit (keys or none), the document does not depend on settings (which keys,
limits) or on data, so it is the same on every machine: JSON with sorted keys, indent 2, a
final newline. tests/service/test_openapi_contract.py fails when the app and the file disagree.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

#: The committed contract, relative to the repository root.
OPENAPI_PATH = Path(__file__).resolve().parents[2] / "openapi" / "openapi.json"


#: The key of the app the document is built from: any key gives the same document, and it
#: appears nowhere in it.
_EXPORT_KEY = "openapi-export-placeholder-key"


def openapi_document(*, keyed: bool = True) -> dict[str, Any]:
    """The app's OpenAPI document, as plain JSON data.

    Built from an app over a store that is never opened (SQLite in memory, connected lazily):
    the document describes routes and models only.

    Args:
        keyed: the document of a service with API keys (the committed contract); False: that
            of an open service.
    """
    from pydantic import SecretStr

    from service.api.app import create_app
    from service.settings import Settings
    from service.store import Store

    keys = [SecretStr(_EXPORT_KEY)] if keyed else []
    store = Store("sqlite://")
    try:
        app = create_app(Settings(api_keys=keys), store)
        document: dict[str, Any] = json.loads(json.dumps(app.openapi()))
    finally:
        store.close()
    return document


def render(document: dict[str, Any]) -> str:
    """The committed text of a document: sorted keys, indent 2, final newline."""
    return json.dumps(document, indent=2, sort_keys=True, ensure_ascii=False) + "\n"


def export(path: Path = OPENAPI_PATH) -> bool:
    """Write the document to ``path``; True when the file changed."""
    text = render(openapi_document())
    if path.exists() and path.read_text(encoding="utf-8") == text:
        return False
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return True


def main(argv: list[str] | None = None) -> int:
    """Command line: regenerate, or ``--check`` that the committed file is current."""
    parser = argparse.ArgumentParser(prog="python -m service.api.openapi_export")
    parser.add_argument("--out", type=Path, default=OPENAPI_PATH, help="file to write")
    parser.add_argument("--check", action="store_true", help="only check; exit 1 if stale")
    args = parser.parse_args(argv)
    if args.check:
        current = args.out.read_text(encoding="utf-8") if args.out.exists() else ""
        if current != render(openapi_document()):
            print(
                f"{args.out} is out of date; run python -m service.api.openapi_export",
                file=sys.stderr,
            )
            return 1
        return 0
    changed = export(args.out)
    print(f"{args.out}: {'written' if changed else 'unchanged'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
