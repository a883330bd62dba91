"""``pitfleet serve`` with one benchmark-only addition: every HTTP response carries ``X-Seen-Ns``.

``X-Seen-Ns`` is the service's ``time.time_ns()`` when its ASGI application first saw the request (before the
service's own guard). With the client's ``time.time_ns()`` just before it sent the request (same machine, same
clock), the difference is the time the request spent between the client and the service: the client library,
the sockets, and the service's event loop before it got to the request. Used by ``service_load.py``; the service
itself never sends the header.

    python benchmarks/_traced_serve.py serve --mine moderate ...
"""

from __future__ import annotations

import sys
import time
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any

import pitfleet.serve.app as app_module
from pitfleet.cli.main import main

_create_app = app_module.create_app


def traced_app(config: Any) -> Any:
    """The service's application, wrapped so that each response says when the request was first seen."""
    app = _create_app(config)

    async def outer(scope: dict[str, Any], receive: Callable[[], Awaitable[dict[str, Any]]],
                    send: Callable[[MutableMapping[str, Any]], Awaitable[None]]) -> None:
        if scope["type"] != "http":
            await app(scope, receive, send)
            return
        seen = str(time.time_ns()).encode()

        async def stamped(message: MutableMapping[str, Any]) -> None:
            if message["type"] == "http.response.start":
                message = {**message, "headers": [*message.get("headers", []), (b"x-seen-ns", seen)]}
            await send(message)

        await app(scope, receive, stamped)

    return outer


app_module.create_app = traced_app  # type: ignore[assignment]  # cmd_serve imports it when it runs

if __name__ == "__main__":
    sys.exit(main())
