"""The ASGI app of the tuning page and the server that runs it.

Security model: the server binds to loopback unless told otherwise (``allow_remote``),
and every request -- the page, its static files, the API -- must carry the random token
of the run (``?token=...`` or the ``X-Piezodob-Token`` header, compared in constant
time); anything else gets 403 before any route runs.  Another local user, or a web
page in the same browser (which can make the browser send requests to loopback, but
cannot read the token), is thereby refused.  The token lives only in the URL printed at
start; the responses forbid caching, framing and sending a referrer.
"""

from __future__ import annotations

import json
import secrets
import socket
import threading
import time
from collections.abc import Awaitable, Callable, MutableMapping
from importlib import resources
from typing import Any
from urllib.parse import parse_qs

from piezodob.errors import ParameterError, PiezodobError
from piezodob.ui.engine import TuningEngine, gains_toml
from piezodob.ui.live import LiveStage

__all__ = ["TOKEN_HEADER", "UIServer", "create_app"]

#: the header a request may carry the token in (else the ``token`` query parameter)
TOKEN_HEADER = "x-piezodob-token"

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

_HEADERS = [(b"cache-control", b"no-store"), (b"referrer-policy", b"no-referrer"),
            (b"x-frame-options", b"DENY"), (b"x-content-type-options", b"nosniff"),
            (b"content-security-policy",
             b"default-src 'self'; img-src 'self' data: blob:; frame-ancestors 'none'; "
             b"base-uri 'none'; form-action 'none'")]


class _TokenGate:
    """ASGI middleware: 403 for any request without the token; the security headers
    on every response."""

    def __init__(self, app: ASGIApp, token: str) -> None:
        self.app = app
        self.token = token.encode()

    def _given(self, scope: Scope) -> bytes:
        for key, value in scope.get("headers", []):
            if key == TOKEN_HEADER.encode():
                return bytes(value)
        q = parse_qs(scope.get("query_string", b"").decode("latin-1"), encoding="latin-1")
        return q.get("token", [""])[0].encode("latin-1")

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        if not secrets.compare_digest(self._given(scope), self.token):
            if scope["type"] == "websocket":
                await send({"type": "websocket.close", "code": 1008})
                return
            body = b"403 forbidden: this page needs the token printed by piezodob ui\n"
            await send({"type": "http.response.start", "status": 403,
                        "headers": [(b"content-type", b"text/plain; charset=utf-8"),
                                    (b"content-length", str(len(body)).encode()),
                                    *_HEADERS]})
            await send({"type": "http.response.body", "body": body})
            return

        async def with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                message["headers"] = [*message.get("headers", []), *_HEADERS]
            await send(message)

        await self.app(scope, receive, with_headers)


def _static_text(name: str) -> str:
    return (resources.files("piezodob.ui") / "static" / name).read_text(encoding="utf-8")


def create_app(token: str, engine: TuningEngine | None = None,
               live: LiveStage | None = None, scenario: str | None = None) -> ASGIApp:
    """The page's ASGI app behind the token gate (module docstring).

    Parameters
    ----------
    token : str
        The run's token.
    engine : TuningEngine, optional
        The computations (default a new one).
    live : LiveStage, optional
        The live tab's connection holder (default a new one).
    scenario : str, optional
        The scenario the page starts with (default the first offered).

    Returns
    -------
    ASGI application
    """
    from starlette.applications import Starlette
    from starlette.concurrency import run_in_threadpool
    from starlette.requests import Request
    from starlette.responses import HTMLResponse, JSONResponse, Response
    from starlette.routing import Mount, Route
    from starlette.staticfiles import StaticFiles

    eng = engine if engine is not None else TuningEngine()
    stage = live if live is not None else LiveStage()
    page = _static_text("index.html")

    def fail(exc: BaseException) -> JSONResponse:
        if isinstance(exc, PiezodobError | ValueError | TypeError):
            msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            return JSONResponse({"error": msg}, status_code=400)
        return JSONResponse({"error": f"internal error ({type(exc).__name__}: {exc})"},
                            status_code=500)

    async def body(request: Request) -> dict[str, Any]:
        try:
            data = await request.json()
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise ParameterError("the request body is not JSON") from None
        if not isinstance(data, dict):
            raise ParameterError("the request body must be a JSON object")
        return data

    def api(fn: Callable[[dict[str, Any]], Any]) -> Callable[[Request], Awaitable[Response]]:
        async def endpoint(request: Request) -> Response:
            try:
                data = await body(request) if request.method == "POST" else dict(
                    request.query_params)
                return JSONResponse(await run_in_threadpool(fn, data))
            except Exception as exc:  # shown on the page; the server carries on
                return fail(exc)
        return endpoint

    async def index(request: Request) -> Response:
        html = page.replace("{{TOKEN}}", token).replace(
            "{{SCENARIO}}", scenario or "")
        return HTMLResponse(html)

    def evaluate(d: dict[str, Any]) -> dict[str, Any]:
        seq = d.get("seq", 0)
        client = str(d.get("client", ""))[:64]
        if isinstance(seq, int) and eng.is_stale(client, seq):
            return {"stale": True, "seq": seq}
        t0 = time.perf_counter()
        out = eng.evaluate(str(d.get("scenario")), str(d.get("controller")),
                           d.get("gains") or {}, d.get("window", 1.0))
        out["seq"] = seq
        out["server_ms"] = (time.perf_counter() - t0) * 1e3
        return out

    def toml(d: dict[str, Any]) -> dict[str, Any]:
        c = str(d.get("controller"))
        return {"toml": gains_toml(c, d.get("gains") or {}), "filename": f"{c}.toml"}

    def port_of(d: dict[str, Any]) -> int:
        p = d.get("port")
        try:
            return int(p)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise ParameterError(f"port must be an integer in [1, 65535], got {p!r}") from None

    routes = [
        Route("/", index),
        Route("/api/scenarios", api(lambda d: {"scenarios": eng.scenarios(),
                                                "initial": scenario})),
        Route("/api/controllers", api(lambda d: eng.controllers(str(d.get("scenario"))))),
        Route("/api/evaluate", api(evaluate), methods=["POST"]),
        Route("/api/toml", api(toml), methods=["POST"]),
        Route("/api/live/state", api(lambda d: stage.state())),
        Route("/api/live/connect", api(lambda d: stage.connect(
            str(d.get("host", "127.0.0.1")), port_of(d), str(d.get("axis", "1")))),
            methods=["POST"]),
        Route("/api/live/disconnect", api(lambda d: stage.disconnect()), methods=["POST"]),
        Route("/api/live/arm", api(lambda d: stage.arm(d.get("armed") is True)),
              methods=["POST"]),
        Route("/api/live/move", api(lambda d: stage.move(d.get("target_um"))),  # type: ignore[arg-type]
              methods=["POST"]),
        Route("/api/live/servo", api(lambda d: stage.set_servo(d.get("on") is True)),
              methods=["POST"]),
        Mount("/static", app=StaticFiles(packages=[("piezodob.ui", "static")]),
              name="static"),
    ]
    return _TokenGate(Starlette(routes=routes), token)


class UIServer:
    """The page's server: a socket bound now (so that the URL is known at once), uvicorn
    serving :func:`create_app` on it.

    Parameters
    ----------
    host : str, default "127.0.0.1"
        Address to bind; anything but loopback needs ``allow_remote``.
    port : int, default 0
        TCP port; 0 picks a free one.
    allow_remote : bool, default False
        Allow a non-loopback ``host`` (the token is then the only protection, sent in
        clear over HTTP).
    scenario : str, optional
        The scenario the page starts with.
    token : str, optional
        Default a fresh ``secrets.token_urlsafe(24)``.

    Raises
    ------
    UsageError
        A non-loopback host without ``allow_remote``, a bad port.
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 0, *, allow_remote: bool = False,
                 scenario: str | None = None, token: str | None = None) -> None:
        import uvicorn

        from piezodob.errors import UsageError
        from piezodob.hw.server import is_loopback

        if not is_loopback(host) and not allow_remote:
            raise UsageError(f"--host {host}: not a loopback address; the page binds to "
                             "loopback unless told otherwise (--allow-remote)")
        if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
            raise UsageError(f"--port must be an integer in [0, 65535], got {port!r}")
        self.token = token or secrets.token_urlsafe(24)
        self.engine = TuningEngine()
        self.live = LiveStage()
        if scenario is not None and scenario not in self.engine.scenarios():
            raise UsageError(f"--scenario {scenario}: not a built-in tracking scenario; "
                             f"offered: {', '.join(self.engine.scenarios())}")
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._sock = socket.create_server((host, port), family=family)
        self._blas: Any = None
        app = create_app(self.token, self.engine, self.live, scenario)
        config = uvicorn.Config(app, log_level="warning", access_log=False, lifespan="off",
                                ws="none")
        self._server = uvicorn.Server(config)
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        """The page's address, token included."""
        host, port = self._sock.getsockname()[:2]
        shown = f"[{host}]" if ":" in str(host) else str(host)
        return f"http://{shown}:{port}/?token={self.token}"

    def serve_forever(self) -> None:
        """Serve in this thread until Ctrl-C (SIGINT) or SIGTERM (uvicorn's handlers in
        the main thread) or :meth:`stop`; then close the stage connection.  BLAS runs
        one thread meanwhile (``threadpoolctl``, process-wide)."""
        from threadpoolctl import threadpool_limits

        # one BLAS thread: the page's small solves and exponentials are 10-100x slower
        # with OpenBLAS's threads spinning on a loaded machine (measured: zoh 15 ms
        # against 0.1 ms); restored when the server stops
        self._blas = threadpool_limits(limits=1, user_api="blas")
        try:
            self._server.run(sockets=[self._sock])
        finally:
            self._blas.restore_original_limits()
            self.live.disconnect()
            self._sock.close()

    def start(self) -> UIServer:
        """Serve in a background thread (tests); :meth:`stop` ends it."""
        self._thread = threading.Thread(target=self.serve_forever, daemon=True,
                                        name="piezodob-ui")
        self._thread.start()
        return self

    def stop(self) -> None:
        """End :meth:`serve_forever` (and its thread, if :meth:`start` started one)."""
        self._server.should_exit = True
        if self._thread is not None:
            self._thread.join(timeout=10)
