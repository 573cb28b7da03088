"""Serve a teaching console: uvicorn on loopback (or ``host``), one URL with a random access token."""

from __future__ import annotations

import asyncio
import secrets
import socket
import sys
import threading
from collections.abc import Callable

from visnav.console.app import create_app
from visnav.console.session import ConsoleSession
from visnav.errors import ConfigError

__all__ = ["serve", "new_token", "LOOPBACK"]

LOOPBACK = "127.0.0.1"


def new_token() -> str:
    """A fresh random access token (URL-safe, 192 bits)."""
    return secrets.token_urlsafe(24)


def _allowed_hosts(host: str, port: int) -> tuple[str, ...] | None:
    if host in ("0.0.0.0", "::", ""):
        return None  # every interface: any Host header (the token is still required)
    names = {host, "localhost", "127.0.0.1"} if host in (LOOPBACK, "localhost") else {host}
    return tuple(f"{n}:{port}" for n in sorted(names))


def _listen(host: str, port: int) -> socket.socket:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        raise ConfigError(f"--host/--port: cannot listen on {host}:{port}: {exc.strerror or exc}") from None
    sock.listen(128)
    sock.set_inheritable(True)
    return sock


def serve(
    session: ConsoleSession,
    *,
    host: str = LOOPBACK,
    port: int = 8765,
    token: str | None = None,
    on_url: Callable[[str], None] | None = None,
    stop: threading.Event | None = None,
) -> None:
    """Start the session's engine and serve its console until interrupted (Ctrl-C, SIGTERM) or ``stop``
    is set (a server run in a thread, e.g. by the tests).

    ``port`` 0 picks a free port; the URL (with the token) is passed to ``on_url`` once the server
    listens (default: printed on stdout)."""
    import uvicorn

    token = token or new_token()

    sock = _listen(host, port)  # a port in use or a foreign address is a one-line error, before serving
    bound = int(sock.getsockname()[1])
    app = create_app(session, token, allowed_hosts=_allowed_hosts(host, bound))

    async def main() -> None:
        config = uvicorn.Config(
            app,
            log_level="warning",
            access_log=False,
            lifespan="off",
            timeout_graceful_shutdown=2,
        )
        server = uvicorn.Server(config)
        task = asyncio.create_task(server.serve(sockets=[sock]))
        while not server.started and not task.done():
            await asyncio.sleep(0.02)
        shown = "127.0.0.1" if host in (LOOPBACK, "0.0.0.0", "") else host
        url = f"http://{shown}:{bound}/?token={token}"
        session.start()
        (on_url or (lambda u: print(u, flush=True)))(url)
        while stop is not None and not task.done():
            if stop.is_set():
                server.should_exit = True
                break
            await asyncio.sleep(0.05)
        await task

    try:
        asyncio.run(main())
    finally:
        session.stop()
        sys.stdout.flush()
