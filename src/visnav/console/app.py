"""The teaching console's web application (Starlette, served by uvicorn).

Security (the console drives a robot):

* every request carries the access token: the ``token`` query parameter (the printed URL, and the
  event stream), the ``visnav_token`` cookie the page sets (``HttpOnly``, ``SameSite=Strict``), or the
  ``X-Visnav-Token`` header; none is 401, a wrong one 403;
* state changes are POSTs of JSON that must carry the token in the ``X-Visnav-Token`` header (a foreign
  page can neither read the token nor set that header on a cross-site request without a CORS preflight,
  which this server never grants: no CSRF), and whose ``Origin``, when sent, is this server;
* the ``Host`` header must be this server's (no DNS rebinding) unless it listens on every interface;
* GETs change nothing; a malformed answer or command is a 4xx with a one-line ``error``, never a 500.
"""

from __future__ import annotations

import asyncio
import hmac
import json
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from importlib import resources
from typing import Any

from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import HTMLResponse, JSONResponse, Response, StreamingResponse
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles

from visnav.console.session import AnswerError, ConsoleSession

__all__ = ["create_app", "TOKEN_COOKIE", "TOKEN_HEADER"]

TOKEN_COOKIE = "visnav_token"
TOKEN_HEADER = "x-visnav-token"
MAX_BODY_BYTES = 2_000_000


def _error(message: str, status: int) -> JSONResponse:
    return JSONResponse({"error": message}, status_code=status)


def create_app(
    session: ConsoleSession, token: str, *, allowed_hosts: tuple[str, ...] | None = None
) -> Starlette:
    """The ASGI app of one console ``session``; ``allowed_hosts`` (host or host:port) for the Host check
    (``None``: any host, for a server bound to every interface)."""
    static_dir = resources.files("visnav.console") / "static"
    template = (resources.files("visnav.console") / "templates" / "index.html").read_text(encoding="utf-8")

    def token_of(request: Request, *, header_only: bool = False) -> str | None:
        header = request.headers.get(TOKEN_HEADER)
        if header_only:
            return header
        return header or request.query_params.get("token") or request.cookies.get(TOKEN_COOKIE)

    def check(request: Request, *, header_only: bool = False) -> Response | None:
        if allowed_hosts is not None:
            host = request.headers.get("host", "")
            if host not in allowed_hosts:
                return _error(f"host {host!r} is not this console's", 403)
        given = token_of(request, header_only=header_only)
        if not given:
            why = "the X-Visnav-Token header" if header_only else "the access token (see the printed URL)"
            return _error(f"unauthorised: this request needs {why}", 401)
        if not hmac.compare_digest(given.encode(), token.encode()):
            return _error("forbidden: wrong access token", 403)
        return None

    async def json_body(request: Request) -> Any:
        origin = request.headers.get("origin")
        if origin is not None:
            host = request.headers.get("host", "")
            if origin not in (f"http://{host}", f"https://{host}"):
                raise AnswerError(f"cross-origin request from {origin!r} refused", 403)
        ctype = request.headers.get("content-type", "").split(";")[0].strip()
        if ctype != "application/json":
            raise AnswerError(f"expected an application/json body, got {ctype or 'none'!r}", 415)
        raw = await request.body()
        if len(raw) > MAX_BODY_BYTES:
            raise AnswerError(f"the body is larger than {MAX_BODY_BYTES} bytes", 413)
        try:
            return json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise AnswerError(f"the body is not JSON: {exc}") from None

    def guarded_get(fn: Callable[[Request], Awaitable[Response]]) -> Callable[[Request], Awaitable[Response]]:
        async def handler(request: Request) -> Response:
            refused = check(request)
            return refused if refused is not None else await fn(request)

        return handler

    def guarded_post(
        fn: Callable[[Any], dict[str, Any]],
    ) -> Callable[[Request], Awaitable[Response]]:
        async def handler(request: Request) -> Response:
            refused = check(request, header_only=True)
            if refused is not None:
                return refused
            try:
                data = await json_body(request)
                result = await asyncio.to_thread(fn, data)
            except AnswerError as exc:
                return _error(str(exc), exc.status)
            return JSONResponse(result)

        return handler

    async def index(request: Request) -> Response:
        page = template.replace("{{TOKEN}}", token).replace("{{WORLD}}", session.world_name)
        response = HTMLResponse(page, headers={"Cache-Control": "no-store", "Referrer-Policy": "no-referrer"})
        response.set_cookie(TOKEN_COOKIE, token, httponly=True, samesite="strict")
        return response

    async def state(request: Request) -> Response:
        return JSONResponse(session.snapshot().data | {"version": session.snapshot().version})

    async def events(request: Request) -> Response:
        async def stream() -> AsyncIterator[bytes]:
            last = -1
            beat = time.monotonic()
            sent: dict[str, Any] = {}  # the images this page already has: not sent again
            while True:
                if await request.is_disconnected():
                    return
                frame = session.snapshot()
                if frame.version != last:
                    last = frame.version
                    beat = time.monotonic()
                    data = frame.data | {"version": frame.version}
                    for key in ("front", "omni"):
                        if data.get(key) is not None and data[key] == sent.get(key):
                            data[key] = None
                        elif data.get(key) is not None:
                            sent[key] = data[key]
                    body = json.dumps(data, allow_nan=False, default=float)
                    yield f"data: {body}\n\n".encode()
                elif time.monotonic() - beat > 10.0:
                    beat = time.monotonic()
                    yield b": keep-alive\n\n"
                await asyncio.sleep(0.015)

        return StreamingResponse(
            stream(), media_type="text/event-stream", headers={"Cache-Control": "no-store"}
        )

    async def store(request: Request) -> Response:
        rows = await asyncio.to_thread(session.store_rows)
        return JSONResponse({"scope": session.scope, "pieces": rows})

    async def bundle(request: Request) -> Response:
        data = await asyncio.to_thread(session.export_bundle)
        return Response(
            json.dumps(data, indent=2, sort_keys=True),
            media_type="application/json",
            headers={"Content-Disposition": f'attachment; filename="knowledge-{session.scope}.json"'},
        )

    async def latency(request: Request) -> Response:
        return JSONResponse(session.latency())

    async def not_found(request: Request, exc: Exception) -> Response:
        return _error(f"no such page: {request.url.path}", 404)

    async def not_allowed(request: Request, exc: Exception) -> Response:
        return _error(f"{request.method} is not allowed on {request.url.path}", 405)

    async def failed(request: Request, exc: Exception) -> Response:  # a bug: say so in one line
        return _error(f"internal error: {type(exc).__name__}: {exc}", 500)

    class TokenStatic(StaticFiles):
        async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
            request = Request(scope, receive)
            refused = check(request)
            if refused is not None:
                await refused(scope, receive, send)
                return
            await super().__call__(scope, receive, send)

    routes = [
        Route("/", guarded_get(index)),
        Route("/api/state", guarded_get(state)),
        Route("/api/events", guarded_get(events)),
        Route("/api/store", guarded_get(store)),
        Route("/api/bundle", guarded_get(bundle)),
        Route("/api/latency", guarded_get(latency)),
        Route("/api/answer", guarded_post(session.submit_answer), methods=["POST"]),
        Route("/api/pan", guarded_post(session.pan), methods=["POST"]),
        Route("/api/walk", guarded_post(session.walk), methods=["POST"]),
        Route("/api/restart", guarded_post(session.restart), methods=["POST"]),
        Route("/api/forget", guarded_post(session.forget), methods=["POST"]),
        Route("/api/import", guarded_post(session.import_bundle), methods=["POST"]),
        Mount("/static", app=TokenStatic(directory=str(static_dir)), name="static"),
    ]
    return Starlette(
        routes=routes,
        exception_handlers={404: not_found, 405: not_allowed, Exception: failed},
    )
